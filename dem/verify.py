"""The DEM verification suite (REFERENCE.md section 6; Chung & Ooi 2011 and classical mechanics).

Each check builds a tiny system, runs the real engine (``dem.step.Engine``) and compares with a closed form:

  hertz_pp_*    head-on sphere-sphere impact, no damping (e = 1) and no friction: peak overlap, peak force,
                contact time vs Hertz theory (dt = t_c / 200, contact start/end interpolated), 2 %.
  hertz_pw_*    the same for a sphere against the floor wall (R* = R, m* = m, E* = E/(1-nu^2)).
  hertz_box_*   the same against a rotated rigid box (body), plus the body's impulse = -particle's.
  restitution_e*_v*  Tsuji damping with the default ContactLaw (tsuji_alpha "exact"): measured e = input e at
                several impact speeds, 1 %.  restitution_poly_*: the LAMMPS polynomial, measured e = the e its
                alpha really gives (an independent ODE solve), 1 %.
  goldman_e_v*  the Goldman normal law: a sphere on the floor wall, restitution at 0.01, 0.1, 1 m/s vs an
                independent ODE solve of m delta'' = -F(delta, delta_dot), 1 %.
  oblique_*     oblique impact on a wall in the gross-sliding regime: v_t' = v_t - mu (1+e) v_n,
                omega' R = 2.5 mu (1+e) v_n (e measured), 1.5 %.
  incline_roll  a sphere on the floor under tilted gravity, tan(theta) < 3.5 mu: a = 5/7 g sin(theta), 1 %.
                (linear_nohistory cannot stick: the sphere creeps at v_slip = F_t/gamma_t, a constant, so the
                acceleration is exact once x_gamma_t is large enough that the creep transient is short: 20.)
  incline_slide tan(theta) > 3.5 mu: a = g (sin(theta) - mu cos(theta)), 1 %.
  mindlin_*     the optional Mindlin spring: the rolling sphere's a = 5/7 g sin(theta) and its contact does not
                creep (slip speed < 1 % of the linear_nohistory creep speed).
  momentum_*    300 colliding spheres in free space (no gravity, no wall contact), damping and friction on:
                linear and angular momentum conserved to round-off.
  energy        the same without damping and friction: kinetic + Hertz elastic energy conserved.
  packing_fraction  from ``dem.bed.check_packing_fraction`` (the periphery engineer's bed), when present.

Each check returns {name, measured, expected, tolerance, unit, passed} (tolerance relative unless the
unit says otherwise).  Needs ``dem.runtime.init`` first.  Nothing here writes files.
"""

from __future__ import annotations

import contextvars
import math

import numpy as np

from dem import diagnostics
from dem.contact import hertz_impact_np
from dem.model import Container, ContactLaw, Material, Model, effective_modulus

RADIUS = 0.003
DENSITY = 1060.0


def _result(name, measured, expected, tolerance, unit, relative=True):
    measured, expected = float(measured), float(expected)
    if relative:
        err = abs(measured - expected) / abs(expected) if expected != 0 else abs(measured)
    else:
        err = abs(measured - expected)
    return {"name": name, "measured": measured, "expected": expected, "tolerance": float(tolerance),
            "unit": unit + ("" if relative else " (absolute tolerance)"),
            "passed": bool(math.isfinite(measured) and err <= tolerance)}


def _mass(r=RADIUS, rho=DENSITY):
    return rho * 4.0 / 3.0 * math.pi * r**3


# Whether the checks' engines sum in fixed point: set by run_checks for the checks it runs (the checks build their
# engines deep inside; a context variable instead of a flag threaded through every one of them).
_FIXED_POINT_SUMS = contextvars.ContextVar("fixed_point_sums", default=False)


def _new_engine(model, fixed_point_sums: bool | None = None):
    """An engine for a check: ``fixed_point_sums`` given, or as run_checks was asked."""
    from dem.step import Engine
    engine = Engine(model)
    engine.fixed_point_sums = _FIXED_POINT_SUMS.get() if fixed_point_sums is None else bool(fixed_point_sums)
    return engine


def _engine_state(model, position, velocity=None, radius=RADIUS, body_half_extents=None, omega=None):
    from dem.state import ParticleArrays, State
    pa = ParticleArrays.from_density(np.asarray(position, float), radius, model.material.density,
                                     velocity=velocity, angular_velocity=omega)
    state = State.from_particles(pa, body_half_extents=body_half_extents)
    return _new_engine(model), state


def _by_id(nd, state):
    """Host copy of a per-particle ndarray in particle-id order."""
    order = np.argsort(state.particle_id.to_numpy()[:state.n_particles])
    return nd.to_numpy()[:state.n_particles][order]


def _crossing(t, gap):
    """Interpolated times where gap (positive apart) changes sign: (first entry, last exit)."""
    inside = np.flatnonzero(gap < 0)
    k0, k1 = inside[0], inside[-1]
    t_in = t[k0 - 1] + (t[k0] - t[k0 - 1]) * gap[k0 - 1] / (gap[k0 - 1] - gap[k0])
    t_out = t[k1] + (t[k1 + 1] - t[k1]) * gap[k1] / (gap[k1] - gap[k1 + 1])
    return t_in, t_out


def _impact(kind, v, restitution=1.0, friction=0.0, steps_per_tc=200, alpha_map=None):
    """Run one head-on impact; returns dict of traces and the theory inputs.  alpha_map None: the
    ContactLaw default (what a config without ``tsuji_alpha`` gets)."""
    material = Material(youngs_modulus=5e7, poisson_ratio=0.3, density=DENSITY, restitution=restitution)
    law = ContactLaw(friction=friction) if alpha_map is None else ContactLaw(friction=friction, tsuji_alpha=alpha_map)
    m = _mass()
    if kind == "pp":
        m_star, r_star, e_star = m / 2, RADIUS / 2, effective_modulus(material, "particle")
    else:
        m_star, r_star, e_star = m, RADIUS, effective_modulus(material, "rigid")
    d_max, f_max, t_c = hertz_impact_np(m_star, r_star, e_star, v)
    dt = t_c / steps_per_tc
    box = Container((-0.05, -0.05, 0.0), (0.05, 0.05, 0.1))
    model = Model(material=material, particle_particle=law, particle_wall=law, particle_body=law, container=box,
                  gravity=(0.0, 0.0, 0.0), dt=dt, reference_speed=max(v, 1e-3))
    gap0 = 0.02 * d_max + 2 * v * dt
    half = None
    if kind == "pp":
        x = [[0.0, 0.0, 0.05 - RADIUS - gap0 / 2], [0.0, 0.0, 0.05 + RADIUS + gap0 / 2]]
        vel = [[0.0, 0.0, v / 2], [0.0, 0.0, -v / 2]]
    elif kind == "pw":
        x = [[0.0, 0.0, RADIUS + gap0]]
        vel = [[0.0, 0.0, -v]]
    else:   # a box rotated about x by 30 deg, its +z' face hit along its normal
        half = [[0.02, 0.01, 0.005]]
        x = None
        vel = None
    if kind == "box":
        ang = math.radians(30.0)
        rot = np.array([[1, 0, 0], [0, math.cos(ang), -math.sin(ang)], [0, math.sin(ang), math.cos(ang)]])
        centre = np.array([0.0, 0.0, 0.05])
        normal = rot @ np.array([0.0, 0.0, 1.0])
        x = [centre + (0.005 + RADIUS + gap0) * normal]
        vel = [-v * normal]
        engine, state = _engine_state(model, x, vel, body_half_extents=half)
        engine.set_bodies(state, [centre], [rot])
    else:
        engine, state = _engine_state(model, x, vel)
        normal = np.array([0.0, 0.0, 1.0])
    engine.prepare(state)
    n_steps = int(2.5 * steps_per_tc)
    times, gaps, forces, body_impulse = [], [], [], np.zeros(3)
    v_before = _relative_normal_velocity(kind, state, normal)
    for _ in range(n_steps):
        engine.step(state)
        pos = _by_id(state.position, state)
        f = _by_id(state.force, state)
        if kind == "pp":
            gap = np.linalg.norm(pos[1] - pos[0]) - 2 * RADIUS
        elif kind == "pw":
            gap = pos[0, 2] - RADIUS
        else:
            gap = (pos[0] - centre) @ normal - 0.005 - RADIUS
            bf, _ = engine.body_wrenches(state)
            body_impulse += bf[0] * dt
        times.append(state.time)
        gaps.append(gap)
        forces.append(np.linalg.norm(f[0]))
    v_after = _relative_normal_velocity(kind, state, normal)
    return {"t": np.array(times), "gap": np.array(gaps), "force": np.array(forces), "theory": (d_max, f_max, t_c),
            "v_before": v_before, "v_after": v_after, "body_impulse": body_impulse, "mass": m, "normal": normal,
            "dt": dt}


def _relative_normal_velocity(kind, state, normal):
    vel = _by_id(state.velocity, state)
    if kind == "pp":
        return float((vel[1] - vel[0])[2])      # closing speed > 0 before
    return float(-(vel[0] @ normal))


def check_hertz(kind: str, v: float = 0.5) -> list[dict]:
    """Peak overlap, peak force and contact time of an undamped frictionless impact vs Hertz theory."""
    run = _impact(kind, v)
    d_max, f_max, t_c = run["theory"]
    t_in, t_out = _crossing(run["t"], run["gap"])
    label = {"pp": "hertz_pp", "pw": "hertz_pw", "box": "hertz_box"}[kind]
    out = [_result(f"{label}_peak_overlap", -run["gap"].min(), d_max, 0.02, "m"),
           _result(f"{label}_peak_force", run["force"].max(), f_max, 0.02, "N"),
           _result(f"{label}_contact_time", t_out - t_in, t_c, 0.02, "s")]
    if kind == "box":
        # The body's impulse balances the particle's momentum change (elastic: 2 m v along the normal).
        expected = -2.0 * run["mass"] * v
        out.append(_result("hertz_box_body_impulse", run["body_impulse"] @ run["normal"], expected, 0.02, "N s"))
    return out


def check_restitution(restitutions=(0.3, 0.5, 0.7, 0.9), speeds=(0.01, 0.1, 1.0)) -> list[dict]:
    """Tsuji damping, sphere-sphere, at several impact speeds.

    restitution_e*_v*: with the default ContactLaw (``tsuji_alpha="exact"``) the measured e equals the input e
    (1 %): the configured restitution is the simulated one.
    restitution_poly_e*_v*: with the REFERENCE/LAMMPS polynomial the measured e is speed-independent and equals
    the restitution that alpha_poly(e) really produces (independent ODE solve, ``restitution_of_tsuji_alpha``),
    which is NOT the input e (e.g. 0.646 for 0.5): that row's 'expected' is the ODE value, 'input' the e asked."""
    from dem.model import restitution_of_tsuji_alpha, tsuji_alpha
    out = []
    for e in restitutions:
        for v in speeds:
            run = _impact("pp", v, restitution=e)          # the default law, as a config gets it
            measured = -run["v_after"] / run["v_before"]
            out.append(_result(f"restitution_e{e:g}_v{v:g}", measured, e, 0.01, "-"))
        e_poly = restitution_of_tsuji_alpha(tsuji_alpha(e))
        for v in speeds:
            run = _impact("pp", v, restitution=e, alpha_map="polynomial")
            measured = -run["v_after"] / run["v_before"]
            res = _result(f"restitution_poly_e{e:g}_v{v:g}", measured, e_poly, 0.01, "-")
            res["input"] = e
            out.append(res)
    return out


GOLDMAN_K = 4.0126e6      # N/m^1.5: 4/3 E* sqrt(R) of the 6 mm plastic sphere against a rigid wall
GOLDMAN_GN = 100.0        # N s/m^1.5: e from 0.84 (0.01 m/s) to 0.65 (1 m/s)


def goldman_restitution_ode(v, k=GOLDMAN_K, g_n=GOLDMAN_GN, m=None) -> float:
    """Restitution of a sphere (mass m) hitting a rigid wall at speed v under the Goldman normal law, by an
    independent ODE solve (scipy ``solve_ivp``, not the engine):  m delta'' = -max(0, k delta^1.5 + G_n delta'
    delta^0.5) from delta = 0, delta' = v until delta returns to 0 (after the force has vanished the sphere
    flies off at constant speed); e = -delta'(exit) / v."""
    from scipy.integrate import solve_ivp
    m = _mass() if m is None else m

    def rhs(t, y):
        d, dv = y
        if d <= 0.0:
            return [dv, 0.0]
        return [dv, -max(k * d**1.5 + g_n * dv * d**0.5, 0.0) / m]

    def leave(t, y):
        return y[0] if t > 0.0 else 1.0
    leave.terminal, leave.direction = True, -1
    d_max = (15.0 * m * v * v / (16.0 * k)) ** 0.4        # elastic peak overlap (k = 4/3 E* sqrt(R*)): scales
    t_c = 2.94 * d_max / v
    sol = solve_ivp(rhs, (0.0, 50.0 * t_c), [0.0, v], events=leave, rtol=1e-11, atol=1e-14 * d_max,
                    max_step=t_c / 500.0)
    return float(-sol.y_events[0][0][1] / v)


def check_goldman(speeds=(0.01, 0.1, 1.0)) -> list[dict]:
    """Goldman normal law (F = k delta^1.5 + G_n delta_dot delta^0.5): a sphere dropped on the floor wall by the
    real engine, restitution vs impact speed against the independent ODE solve (1 %); its e falls with speed."""
    m = _mass()
    law = ContactLaw(normal="goldman", goldman_k=GOLDMAN_K, goldman_gn=GOLDMAN_GN, friction=0.0)
    material = Material(youngs_modulus=5e7, poisson_ratio=0.3, density=DENSITY, restitution=0.5)
    out = []
    for v in speeds:
        d_max = (15.0 * m * v * v / (16.0 * GOLDMAN_K)) ** 0.4
        t_c = 2.94 * d_max / v
        dt = t_c / 200
        model = Model(material=material, particle_particle=law, particle_wall=law, particle_body=law,
                      container=Container((-0.05, -0.05, 0.0), (0.05, 0.05, 0.1)), gravity=(0.0, 0.0, 0.0),
                      dt=dt, reference_speed=v)
        engine, state = _engine_state(model, [[0.0, 0.0, RADIUS + 2 * v * dt]], [[0.0, 0.0, -v]])
        engine.step(state, int(2.5 * t_c / dt))
        measured = _by_id(state.velocity, state)[0, 2] / v
        out.append(_result(f"goldman_e_v{v:g}", measured, goldman_restitution_ode(v), 0.01, "-"))
    return out


def check_oblique(v_n=0.2, v_t=2.0, mu=0.2, restitution=0.5) -> list[dict]:
    """Oblique impact of a non-spinning sphere on the floor in the gross-sliding regime."""
    if not v_t > 3.5 * mu * (1 + restitution) * v_n:
        raise ValueError("oblique check must be in the gross-sliding regime v_t > 3.5 mu (1+e) v_n")
    material = Material(youngs_modulus=1e9, poisson_ratio=0.3, density=DENSITY, restitution=restitution)
    law = ContactLaw(friction=mu, x_gamma_t=1.0)
    m = _mass()
    _, _, t_c = hertz_impact_np(m, RADIUS, effective_modulus(material, "rigid"), v_n)
    dt = t_c / 200
    model = Model(material=material, particle_particle=law, particle_wall=law, particle_body=law,
                  container=Container((-0.5, -0.05, 0.0), (0.5, 0.05, 0.1)), gravity=(0, 0, 0), dt=dt,
                  reference_speed=v_n)
    engine, state = _engine_state(model, [[0.0, 0.0, RADIUS + 2 * v_n * dt]], [[v_t, 0.0, -v_n]])
    engine.step(state, int(1.5 * t_c / dt) + 5)
    vel = _by_id(state.velocity, state)[0]
    omega = _by_id(state.angular_velocity, state)[0]
    e_meas = vel[2] / v_n
    impulse = mu * (1 + e_meas) * v_n
    # The sphere moves along +x on a floor below it: friction spins it about +y.
    return [_result("oblique_tangential_velocity", vel[0], v_t - impulse, 0.015, "m/s"),
            _result("oblique_spin", omega[1] * RADIUS, 2.5 * impulse, 0.015, "m/s")]


def _incline(theta_deg, mu, duration=0.04, x_gamma_t=20.0, tangential="coulomb_nohistory", with_slip=False):
    material = Material(youngs_modulus=5e7, poisson_ratio=0.3, density=DENSITY, restitution=0.5)
    law = ContactLaw(friction=mu, x_gamma_t=x_gamma_t, tangential=tangential)
    th = math.radians(theta_deg)
    g = 9.81
    gravity = (g * math.sin(th), 0.0, -g * math.cos(th))
    m = _mass()
    e_star = effective_modulus(material, "rigid")
    # Start at the static overlap under the normal load, at rest: no bouncing transient.
    delta0 = (m * g * math.cos(th) / (4.0 / 3.0 * e_star * math.sqrt(RADIUS))) ** (2.0 / 3.0)
    model = Model(material=material, particle_particle=law, particle_wall=law, particle_body=law,
                  container=Container((0.0, -0.05, 0.0), (1.0, 0.05, 0.1)), gravity=gravity)
    engine, state = _engine_state(model, [[0.01, 0.0, RADIUS - delta0]], [[0.0, 0.0, 0.0]])
    dt = engine.prepare(state)
    chunk = max(int(0.002 / dt), 1)
    times, speeds, slips = [], [], []
    while state.time < duration:
        engine.step(state, chunk)
        times.append(state.time)
        speeds.append(_by_id(state.velocity, state)[0, 0])
        lever = _by_id(state.position, state)[0, 2]            # centre height = distance to the contact point
        slips.append(speeds[-1] - lever * _by_id(state.angular_velocity, state)[0, 1])
    t, s = np.array(times), np.array(speeds)
    late = t > duration / 3
    accel = float(np.polyfit(t[late], s[late], 1)[0])
    if with_slip:
        return accel, g, th, float(np.mean(np.abs(np.array(slips)[late])))
    return accel, g, th


def check_incline() -> list[dict]:
    """Rolling (tan theta < 3.5 mu) and sliding (tan theta > 3.5 mu) on the floor under tilted gravity."""
    a_roll, g, th = _incline(20.0, 0.5)
    assert math.tan(th) < 3.5 * 0.5
    a_slide, g, th2 = _incline(30.0, 0.1)
    assert math.tan(th2) > 3.5 * 0.1
    return [_result("incline_roll", a_roll, 5.0 / 7.0 * g * math.sin(th), 0.01, "m/s^2"),
            _result("incline_slide", a_slide, g * (math.sin(th2) - 0.1 * math.cos(th2)), 0.01, "m/s^2")]


def check_mindlin() -> list[dict]:
    """The optional Mindlin law sticks where linear_nohistory creeps: a sphere rolling down the incline
    (tan theta < 3.5 mu) keeps a = 5/7 g sin(theta) with both laws, but its contact-point slip speed is the creep
    F_t / gamma_t without history and (almost) zero with the Mindlin spring (x_gamma_t = 1 for both)."""
    a_m, g, th, slip_m = _incline(20.0, 0.5, duration=0.03, x_gamma_t=1.0, tangential="mindlin", with_slip=True)
    _, _, _, slip_c = _incline(20.0, 0.5, duration=0.03, x_gamma_t=1.0, with_slip=True)
    return [_result("mindlin_incline_roll", a_m, 5.0 / 7.0 * g * math.sin(th), 0.01, "m/s^2"),
            _result("mindlin_slip_over_nohistory_creep", slip_m / slip_c, 0.0, 0.01, "ratio", relative=False)]


def _cluster(restitution, mu, n_side=(7, 7, 6), seed=3, speed=0.3):
    rng = np.random.default_rng(seed)
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n_side], indexing="ij"), -1).reshape(-1, 3)
    radius = RADIUS * rng.uniform(0.95, 1.05, idx.shape[0])
    pos = 0.2 + (idx - np.array(n_side) / 2) * 2.15 * RADIUS + rng.uniform(-2e-4, 2e-4, idx.shape)
    vel = rng.normal(0.0, speed, idx.shape)
    omega = rng.normal(0.0, 30.0, idx.shape)
    material = Material(youngs_modulus=5e7, poisson_ratio=0.3, density=DENSITY, restitution=restitution)
    law = ContactLaw(friction=mu, x_gamma_t=1.0)
    model = Model(material=material, particle_particle=law, particle_wall=law, particle_body=law,
                  container=Container((0.0, 0.0, 0.0), (0.4, 0.4, 0.4), open_top=False), gravity=(0, 0, 0),
                  dt=2e-6, reference_speed=1.0)
    from dem.state import ParticleArrays, State
    pa = ParticleArrays.from_density(pos, radius, DENSITY, velocity=vel, angular_velocity=omega)
    state = State.from_particles(pa)
    return _new_engine(model), state, model


def check_momentum(steps=4000) -> list[dict]:
    """Free space, damping and friction on: linear and angular momentum change only by round-off."""
    engine, state, _ = _cluster(restitution=0.5, mu=0.3)
    engine.prepare(state)
    p0, l0 = diagnostics.momentum(engine, state)
    ke0 = diagnostics.kinetic_energy(engine, state)
    d = state.to_numpy()
    p_scale = float(np.sum(d["mass"] * np.linalg.norm(d["velocity"], axis=1)))
    l_scale = p_scale * 0.2
    engine.step(state, steps)
    p1, l1 = diagnostics.momentum(engine, state)
    collided = diagnostics.kinetic_energy(engine, state) < 0.9 * ke0     # the spheres did collide (damped contacts)
    d = state.to_numpy()
    far = float(np.min(np.minimum(d["position"] - d["radius"][:, None], 0.4 - d["position"] - d["radius"][:, None])))
    ok_setup = collided and far > 0
    return [_result("momentum_linear", np.linalg.norm(p1 - p0) / p_scale if ok_setup else np.inf, 0.0, 1e-12,
                    "relative", relative=False),
            _result("momentum_angular", np.linalg.norm(l1 - l0) / l_scale if ok_setup else np.inf, 0.0, 1e-12,
                    "relative", relative=False)]


def elastic_energy_np(position, radius, e_star_pp, e_star_wall, container: Container) -> float:
    """Hertz elastic energy 8/15 E* sqrt(R*) delta^2.5 summed over pairs (k-d tree) and walls."""
    from scipy.spatial import cKDTree
    tree = cKDTree(position)
    pairs = tree.query_pairs(2.0 * radius.max(), output_type="ndarray")
    energy = 0.0
    if pairs.size:
        i, j = pairs[:, 0], pairs[:, 1]
        delta = radius[i] + radius[j] - np.linalg.norm(position[i] - position[j], axis=1)
        r_star = radius[i] * radius[j] / (radius[i] + radius[j])
        hit = delta > 0
        energy += float(np.sum(8.0 / 15.0 * e_star_pp * np.sqrt(r_star[hit]) * delta[hit] ** 2.5))
    for row in container.planes():
        s = (position - row[:3]) @ row[3:]
        delta = radius - s
        hit = delta > 0
        energy += float(np.sum(8.0 / 15.0 * e_star_wall * np.sqrt(radius[hit]) * delta[hit] ** 2.5))
    return energy


def check_energy(steps=4000) -> list[dict]:
    """No damping (e = 1) and no friction: kinetic + elastic energy is conserved (velocity Verlet, dt ~ t_c/50)."""
    engine, state, model = _cluster(restitution=1.0, mu=0.0)
    engine.prepare(state)
    e_pp = effective_modulus(model.material, "particle")
    e_w = effective_modulus(model.material, "rigid")

    def total():
        d = state.to_numpy()
        return diagnostics.kinetic_energy(engine, state) + elastic_energy_np(d["position"], d["radius"], e_pp, e_w,
                                                                 model.container)
    e0 = total()
    worst = 0.0
    for _ in range(10):
        engine.step(state, steps // 10)
        worst = max(worst, abs(total() - e0) / e0)
    return [_result("energy_conservation", worst, 0.0, 1e-3, "relative", relative=False)]


def check_packing() -> list[dict]:
    """The settled bed's packing fraction, from the periphery engineer's ``dem.bed.check_packing_fraction``."""
    try:
        from dem.bed import check_packing_fraction
    except ImportError:
        return [{"name": "packing_fraction", "measured": float("nan"), "expected": 0.605, "tolerance": 0.035,
                 "unit": "-", "passed": False,
                 "note": "dem.bed.check_packing_fraction is not available yet (periphery engineer's module)"}]
    result = check_packing_fraction()
    return [result] if isinstance(result, dict) else list(result)


CHECKS = {
    "hertz_pp": lambda: check_hertz("pp"),
    "hertz_pw": lambda: check_hertz("pw"),
    "hertz_box": lambda: check_hertz("box"),
    "restitution": check_restitution,
    "goldman": check_goldman,
    "oblique": check_oblique,
    "incline": check_incline,
    "mindlin": check_mindlin,
    "momentum": check_momentum,
    "energy": check_energy,
    "packing_fraction": check_packing,
}


def run_checks(only=None, *, fixed_point_sums: bool = False) -> list[dict]:
    """Run every check (or those whose group name or result name contains ``only``) and return the results.

    fixed_point_sums: the checks' engines sum their contacts in fixed point (``Engine.fixed_point_sums``; the
    packing check's bed is settled with the default sums, as every bed is).
    Needs ``dem.runtime.init`` first; initialises the CPU runtime itself when nobody has."""
    from dem import runtime
    if not runtime.is_initialised():
        runtime.init("cpu")
    results = []
    token = _FIXED_POINT_SUMS.set(bool(fixed_point_sums))
    try:
        for group, fn in CHECKS.items():
            if only is not None and only not in group and not only.startswith(group.split("_")[0]):
                continue
            for res in fn():
                if only is None or only in res["name"] or only in group:
                    results.append(res)
    finally:
        _FIXED_POINT_SUMS.reset(token)
    return results


def reproducibility_case(steps: int = 300, tangential: str = "coulomb_nohistory", seed: int = 7,
                         n_side=(9, 9, 8), fixed_point_sums: bool = False) -> dict:
    """A small busy system for bitwise comparisons (threads, restarts): a polydisperse cloud falling in a
    box onto a rotated, moving body, friction and damping on, many neighbour rebuilds and reorders.

    Returns the final ``state.to_numpy()`` plus ``body_force_series``/``body_torque_series`` (steps, B, 3)."""
    from dem.state import ParticleArrays, State
    rng = np.random.default_rng(seed)
    idx = np.stack(np.meshgrid(*[np.arange(k) for k in n_side], indexing="ij"), -1).reshape(-1, 3)
    rng.shuffle(idx)                                    # memory order unrelated to space: the sort must work
    pos = np.array([0.006, 0.006, 0.006]) + idx * 0.0062 + rng.uniform(-1e-4, 1e-4, idx.shape)
    ang = 0.4
    rot = np.array([[math.cos(ang), -math.sin(ang), 0], [math.sin(ang), math.cos(ang), 0], [0, 0, 1]])
    centre, half = np.array([0.035, 0.035, 0.03]), np.array([0.015, 0.006, 0.004])
    local = (pos - centre) @ rot
    gap = np.linalg.norm(local - np.clip(local, -half, half), axis=1)
    pos = pos[gap > RADIUS * 1.02 + 2e-4]               # a hole for the body, particles just clear of it
    radius = RADIUS * rng.uniform(0.98, 1.02, pos.shape[0])
    vel = rng.normal(0.0, 0.3, pos.shape)
    material = Material(restitution=0.5)
    pp = ContactLaw(friction=0.1, tangential=tangential)
    pw = ContactLaw(friction=0.3, tangential=tangential)
    pb = ContactLaw(friction=0.4, tangential=tangential)
    model = Model(material=material, particle_particle=pp, particle_wall=pw, particle_body=pb,
                  container=Container((0.0, 0.0, 0.0), (0.07, 0.07, 0.1)), dt=1e-5)
    state = State.from_particles(ParticleArrays.from_density(pos, radius, DENSITY, velocity=vel),
                                 body_half_extents=[half])
    engine = _new_engine(model, fixed_point_sums)
    forces, torques = [], []
    for k in range(steps):
        engine.set_bodies(state, [centre + [0.0, 0.2 * k * 1e-5, 0.0]], [rot], [[0.0, 0.2, 0.0]], [[0, 0, 1.0]])
        engine.step(state)
        f, t = engine.body_wrenches(state)
        forces.append(f)
        torques.append(t)
    out = state.to_numpy()
    out["body_force_series"] = np.array(forces)
    out["body_torque_series"] = np.array(torques)
    out["rebuilds"] = np.array(engine.rebuilds)
    return out
