"""The run-config schema: defaults, overrides, and every problem named by its key path before any work."""

import pytest

from validation.config import ConfigError, SwimConfig, load_config, parse_overrides


def problems_of(overrides=None, text=None, tmp_path=None):
    path = None
    if text is not None:
        path = tmp_path / "c.toml"
        path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path, parse_overrides(overrides) if overrides else None)
    return info.value.problems


def test_defaults_are_the_paper_robot():
    cfg = load_config()
    assert cfg.robot.link_length == 0.147 and cfg.robot.link_width == 0.028 and cfg.robot.link_height == 0.054
    assert cfg.robot.total_mass == 0.56 and cfg.robot.friction == 0.4 and cfg.robot.burial_depth == 0.055
    assert cfg.particles.diameter == 0.006 and cfg.particles.density == 1060
    assert cfg.geometry().body_length == pytest.approx(0.441)


def test_all_field_problems_are_reported_at_once(tmp_path):
    problems = problems_of(text="[gait]\namplitude = -1\nfrequency = 0\n[robot]\nlink_width = 0\n[extra]\nx = 1\n",
                           tmp_path=tmp_path)
    joined = " | ".join(problems)
    for key in ("gait.amplitude", "gait.frequency", "robot.link_width", "extra: unknown key"):
        assert key in joined
    assert len(problems) == 4


@pytest.mark.parametrize("override, key", [
    (["robot.burial_depth=0.2"], "robot.burial_depth"),  # below the floor
    (["gait.amplitude=2.9"], "gait.amplitude"),  # back and front links touch
    (["particles.diameter=0.01"], "particles.diameter"),  # too coarse for the link width
    (["bed.length=0.3"], "bed.length"),  # robot longer than the bed
    (["robot.link_length=-0.1"], "robot.link_length"),
    (["gait.name='spiral'"], "gait.name"),
    (["run.threads=0"], "run.threads"),
    (["drag.angles_deg=[0, 120]"], "angles_deg"),
])
def test_inconsistent_configs_are_refused(override, key):
    problems = problems_of(override)
    assert any(key in p for p in problems), problems


def test_bad_toml_and_missing_file(tmp_path):
    assert "not valid TOML" in problems_of(text="[gait\n", tmp_path=tmp_path)[0]
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(tmp_path / "missing.toml")


def test_overrides_and_digest():
    a = load_config(overrides=parse_overrides(["gait.amplitude=1.2", "gait.direction=ccw"]))
    assert a.gait.amplitude == 1.2 and a.gait.direction == "ccw"
    b = load_config(overrides=parse_overrides(["gait.amplitude=1.2", "gait.direction=ccw"]))
    assert a.digest() == b.digest() != load_config().digest()
    assert SwimConfig.model_validate(a.resolved()) == a


def test_scheduling_keys_are_in_no_digest():
    """run.threads and run.keep_awake change how fast a run goes, not a bit of it: no digest sees them."""
    base = load_config()
    other = load_config(overrides=parse_overrides(["run.threads=1", "run.keep_awake=true"]))
    assert other.run.keep_awake is True and base.run.keep_awake is False
    assert other.digest() == base.digest() and other.drag_digest() == base.drag_digest()
    with pytest.raises(ValueError, match="keep_awake"):
        load_config(overrides=parse_overrides(["run.keep_awake=1"]))


def test_shipped_configs_are_valid():
    from pathlib import Path
    configs = sorted(Path(__file__).resolve().parents[1].joinpath("configs").glob("*.toml"))
    assert configs, "configs/ holds the shipped configurations"
    for path in configs:
        if path.name.startswith(("ci_", "quickstart", "swim", "drag")):
            load_config(path)


# ------------------------------------------------------------------------------------------------ [contact]
def test_contact_table_maps_to_the_engine_laws():
    from validation.runs.medium import dem_model
    cfg = load_config(overrides=parse_overrides([
        "contact.particle_wall.tangential='mindlin'", "contact.particle_wall.x_gamma_t=0.5",
        "contact.particle_body.normal='goldman'", "contact.particle_body.goldman_k=1e5",
        "contact.particle_body.goldman_gn=2.0", "contact.particle_particle.tsuji_alpha='polynomial'"]))
    model = dem_model(cfg)
    pp, pw, pb = model.particle_particle, model.particle_wall, model.particle_body
    assert (pp.tsuji_alpha, pp.friction, pp.tangential) == ("polynomial", cfg.particles.friction, "coulomb_nohistory")
    assert (pw.tangential, pw.x_gamma_t, pw.friction, pw.tsuji_alpha) == ("mindlin", 0.5, cfg.particles.wall_friction,
                                                                           "exact")
    assert (pb.normal, pb.goldman_k, pb.goldman_gn, pb.friction) == ("goldman", 1e5, 2.0, cfg.robot.friction)


def test_contact_defaults_simulate_the_configured_restitution():
    cfg = load_config()
    for kind in ("particle_particle", "particle_wall", "particle_body"):
        law = getattr(cfg.contact, kind)
        assert (law.normal, law.tangential, law.tsuji_alpha, law.x_gamma_t) == ("hertz_tsuji", "coulomb_nohistory",
                                                                                 "exact", 1.0)


def test_mindlin_rescale_is_accepted_where_the_engine_has_it():
    from dem.model import TANGENTIAL_LAWS
    if "mindlin_rescale" not in TANGENTIAL_LAWS:
        pytest.skip("the engine has no mindlin_rescale yet")
    cfg = load_config(overrides=parse_overrides(["contact.particle_particle.tangential='mindlin_rescale'"]))
    assert cfg.contact.particle_particle.tangential == "mindlin_rescale"


@pytest.mark.parametrize("override, key", [
    (["contact.particle_wall.tangential='sticky'"], "contact.particle_wall.tangential"),
    (["contact.particle_body.normal='goldman'"], "goldman_k and goldman_gn"),
    (["contact.particle_particle.goldman_k=1e5"], "only apply to normal = 'goldman'"),
    (["contact.particle_particle.tsuji_alpha='fitted'"], "contact.particle_particle.tsuji_alpha"),
    (["contact.particle_particle.x_gamma_t=-1"], "contact.particle_particle.x_gamma_t"),
    (["contact.particle_particle.friction=0.3"], "contact.particle_particle.friction: unknown key"),
    (["contact.particle_fluid.normal='goldman'"], "contact.particle_fluid: unknown key"),
])
def test_bad_contact_keys_are_named(override, key):
    problems = problems_of(override)
    assert any(key in p for p in problems), problems


def test_bed_cache_key_follows_the_contact_law():
    from dem.bed import bed_key, settling_model_json
    from validation.runs.medium import bed_spec, dem_model
    keys = set()
    for extra in ([], ["contact.particle_particle.tsuji_alpha='polynomial'"],
                  ["contact.particle_wall.tangential='mindlin'"], ["contact.particle_particle.x_gamma_t=0.5"]):
        cfg = load_config(overrides=parse_overrides(extra))
        keys.add(bed_key(bed_spec(cfg), settling_model_json(dem_model(cfg))))
    assert len(keys) == 4


def test_a_bed_settled_with_one_restitution_swims_with_another():
    # particles.settling_restitution: the bed settles as the e = 0.5 medium does (the same cache key, so the same
    # bed), the swim dissipates with e = 0.9; unset, the key is absent from the digest (runs before it keep theirs)
    from dem.bed import bed_key, settling_model_json
    from validation.runs.medium import bed_spec, dem_model
    base = load_config(overrides=parse_overrides(["particles.restitution=0.5"]))
    e09 = load_config(overrides=parse_overrides(["particles.restitution=0.9"]))
    split = load_config(overrides=parse_overrides(["particles.restitution=0.9",
                                                   "particles.settling_restitution=0.5"]))
    key = lambda c: bed_key(bed_spec(c), settling_model_json(dem_model(c, settling=True)), arch="cpu")
    assert key(split) == key(base) != key(e09)
    assert dem_model(split).material.restitution == 0.9 and dem_model(split, settling=True).material.restitution == 0.5
    assert dem_model(base, settling=True).material.restitution == 0.5
    assert len({base.digest(), e09.digest(), split.digest()}) == 3
    same = load_config(overrides=parse_overrides(["particles.restitution=0.5",
                                                  "particles.settling_restitution=0.5"]))
    assert same.digest() != base.digest()  # set explicitly it is in the digest, even at the same value
    with pytest.raises(ValueError, match="settling_restitution"):
        load_config(overrides=parse_overrides(["particles.settling_restitution=1.5"]))


def test_lammps_compared_configs_pin_the_polynomial():
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    cfg = load_config(root / "configs" / "drag_small.toml")
    assert {getattr(cfg.contact, k).tsuji_alpha for k in ("particle_particle", "particle_wall",
                                                           "particle_body")} == {"polynomial"}


# ------------------------------------------------------------------------------------------------ finite numbers
@pytest.mark.parametrize("override, key", [
    ("gait.frequency=inf", "gait.frequency"), ("gait.frequency=nan", "gait.frequency"),
    ("bed.length=inf", "bed.length"), ("robot.link_length=nan", "robot.link_length"),
    ("run.dt=inf", "run.dt"), ("run.resettle_time=inf", "run.resettle_time"),
    ("gait.ramp_cycles=inf", "gait.ramp_cycles"), ("particles.youngs_modulus=inf", "particles.youngs_modulus"),
    ("drag.travel=inf", "drag.travel"), ("drag.speeds=[0.1, inf]", "drag.speeds.1"),
    ("contact.particle_body.x_gamma_t=inf", "contact.particle_body.x_gamma_t"),
])
def test_inf_and_nan_give_the_same_error_naming_the_key(override, key):
    problems = problems_of([override])
    assert any(p.startswith(key) and "finite number" in p for p in problems), problems


def test_metal_is_refused_up_front():
    problems = problems_of(["run.arch='metal'"])
    assert any("run" in p and "metal" in p and "f64" in p for p in problems), problems


# ------------------------------------------------------------------------------------------------ [rft].law
def test_rft_law_is_checked_and_resolved_beside_the_config(tmp_path, monkeypatch):
    import json
    from rft_model.laws import preset
    (tmp_path / "laws").mkdir()
    (tmp_path / "laws" / "good.json").write_text(json.dumps(preset("plastic-6mm").to_dict()))
    (tmp_path / "c.toml").write_text('[rft]\nlaw = "laws/good.json"\n')
    monkeypatch.chdir("/")
    cfg = load_config(tmp_path / "c.toml")
    assert cfg.rft.law == str((tmp_path / "laws" / "good.json").resolve())
    assert load_config(overrides={"rft": {"law": "viscous"}}).rft.law == "viscous"


@pytest.mark.parametrize("content, words", [
    (None, "neither a preset"),
    ("not json", "unreadable"),
    ('{"format": "sandswim-law/1", "kind": "tabulated", "psi": [0, 1.5], "F_par": [0, 0], "F_perp": [0, 0]}',
     "all zero"),
    ('{"format": "sandswim-law/1", "kind": "tabulated", "psi": [0, 1.5], "F_par": [1, -1], "F_perp": [1, 2]}',
     ">= 0"),
    ('{"format": "sandswim-law/1", "kind": "maladen", "C_S": 1, "C_F": -0.2, "C_L": 0.5, "gamma": 1}', "C_F"),
])
def test_bad_rft_laws_are_refused_before_any_run(tmp_path, content, words):
    if content is not None:
        (tmp_path / "law.json").write_text(content)
    problems = problems_of(text='[rft]\nlaw = "law.json"\n', tmp_path=tmp_path)
    assert len(problems) == 1 and problems[0].startswith("rft.law") and words in problems[0], problems


def test_robot_start_x_moves_the_start_and_is_in_the_digest_only_when_set():
    from pathlib import Path
    from validation.runs.swim import initial_robot_state
    study = Path(__file__).resolve().parents[1] / "configs" / "validation_study.toml"
    # the first study base (results/validation/study/runs/9cca07c9c326d9a5, 2 Hz) ran before the key existed: at 0
    # the digest is still that run's
    first_base = ["bed.length=0.76", "gait.cycles=4", "gait.frequency=2.0", "run.output_every=70"]
    first = load_config(study, parse_overrides(first_base + ["robot.start_x=0"]))
    assert first.digest() == "9cca07c9c326d9a5"
    moved = load_config(study, parse_overrides(first_base + ["robot.start_x=-0.05"]))
    assert moved.digest() != first.digest() and moved.drag_digest() == first.drag_digest()
    for cfg in (first, moved):
        pose = initial_robot_state(cfg, 0.12).pose
        assert tuple(pose) == (0.38 + cfg.robot.start_x, 0.24, 0.0)
    # the straight robot (3 x 14.7 cm) must stay inside the 76 cm bed: |start_x| < 0.38 - 0.2205
    load_config(study, parse_overrides(["bed.length=0.76", "robot.start_x=-0.159"]))
    with pytest.raises(ConfigError) as info:
        load_config(study, parse_overrides(["bed.length=0.76", "robot.start_x=0.16"]))
    assert any("robot.start_x" in p and "0.1595" in p for p in info.value.problems), info.value.problems


def test_contact_sums_selects_the_engine_mode_and_is_in_the_digests_only_when_fixed_point(taichi_runtime):
    """run.contact_sums: "gather" (default) keeps every committed run's digest (the pinned study digest of
    test_robot_start_x_... and the drag digests of test_drag hold it too); "fixed_point" is another trajectory
    (a different summation), so both digests change; the engine a run makes sums that way."""
    from validation.runs.medium import dem_model, make_engine
    base = load_config()
    gather = load_config(overrides=parse_overrides(["run.contact_sums='gather'"]))
    fixed = load_config(overrides=parse_overrides(["run.contact_sums='fixed_point'"]))
    assert base.run.contact_sums == "gather" and "contact_sums" in base.resolved()["run"]
    assert gather.digest() == base.digest() and gather.drag_digest() == base.drag_digest()
    assert fixed.digest() != base.digest() and fixed.drag_digest() != base.drag_digest()
    assert SwimConfig.model_validate(fixed.resolved()).digest() == fixed.digest()
    assert any("run.contact_sums" in p for p in problems_of(["run.contact_sums='atomic'"]))
    model = dem_model(base, 3)
    assert make_engine(fixed, model).fixed_point_sums and not make_engine(base, model).fixed_point_sums
