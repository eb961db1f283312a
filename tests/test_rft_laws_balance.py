"""Force laws, law files, link integrals and the batched balance solver."""

import json

import numpy as np
import pytest

from rft_model import balance, laws
from rft_model.balance import Quadrature

PLASTIC = laws.preset("plastic-6mm")
GLASS = laws.preset("glass-3mm")


def test_presets_carry_reference_values():
    assert (PLASTIC.C_S, PLASTIC.C_F, PLASTIC.C_L, PLASTIC.gamma) == (1.0, 0.436, -0.215, 1.55)
    assert (GLASS.C_S, GLASS.C_F, GLASS.C_L, GLASS.gamma) == (7.70, 2.79, -2.03, 1.57)
    assert PLASTIC.provenance and GLASS.provenance


def test_maladen_force_matches_its_psi_form():
    psi = np.linspace(0.01, np.pi / 2 - 0.01, 40)
    for sign_t, sign_n in ((1, 1), (-1, 1), (1, -1)):
        v_t, v_n = sign_t * np.cos(psi) * 3.0, sign_n * np.sin(psi) * 3.0  # speed 3: rate independence
        f_t, f_n = GLASS.force_per_length(v_t, v_n)
        assert np.allclose(f_t, -sign_t * GLASS.F_par(psi))
        assert np.allclose(f_n, -sign_n * GLASS.F_perp(psi))
    assert GLASS.F_perp(np.pi / 2) == pytest.approx(7.70 * np.sin(np.arctan(1.57)))
    assert GLASS.F_par(0.0) == pytest.approx(2.79 - 2.03)


@pytest.mark.parametrize("law", [PLASTIC, GLASS, laws.Viscous(drag_ratio=2.0)])
def test_exact_link_integral_matches_fine_quadrature(law):
    rng = np.random.default_rng(3)
    a, b, omega = rng.normal(size=(3, 200))
    a[:20] = 0.0  # purely transverse links
    omega[20:40] = 1e-9  # links that barely rotate (Gauss fallback)
    b[40:60] = 0.0
    length = 1 / 3
    eps = np.full(200, 1e-4)
    exact = law.link_resultant(a, b, omega, length, eps)
    n = 20000
    s = (np.arange(n) + 0.5) / n * length - length / 2
    f_t, f_n = law.force_per_length(a[:, None] + 0 * s, b[:, None] + omega[:, None] * s, eps[:, None])
    quad = (f_t.sum(-1) * length / n, f_n.sum(-1) * length / n, (f_n * s).sum(-1) * length / n)
    for e, q in zip(exact, quad):
        assert np.allclose(e, q, atol=2e-6, rtol=1e-5)


def test_viscous_connection_at_straight_shape_matches_reference():
    A = balance.viscous_connection(np.zeros(2))
    assert np.allclose(A[0], [0, 0], atol=1e-14)
    assert np.allclose(A[1], [-1 / 18, -1 / 18], atol=1e-12)
    assert np.allclose(A[2], [0.25926, -0.25926], atol=5e-6)


def test_nonlinear_solver_reproduces_exact_viscous_solution():
    rng = np.random.default_rng(4)
    alpha = rng.uniform(-2, 2, (100, 2))
    alpha_dot = rng.normal(size=(100, 2))
    law = laws.Viscous()
    sol = balance.solve_body_velocity(law, alpha, alpha_dot, xi0=np.zeros((100, 3)))
    assert sol.converged.all()
    assert np.allclose(sol.xi, balance.viscous_body_velocity(alpha, alpha_dot), atol=1e-10)


def test_granular_balance_is_rate_independent_and_odd():
    rng = np.random.default_rng(5)
    alpha = rng.uniform(-2, 2, (60, 2))
    theta = rng.uniform(0, 2 * np.pi, 60)
    alpha_dot = np.c_[np.cos(theta), np.sin(theta)]
    base = balance.solve_body_velocity(PLASTIC, alpha, alpha_dot)
    assert base.converged.all()
    for lam in (0.01, 7.0):
        scaled = balance.solve_body_velocity(PLASTIC, alpha, lam * alpha_dot)
        assert np.allclose(scaled.xi, lam * base.xi, atol=1e-8 * lam)
    flipped = balance.solve_body_velocity(PLASTIC, alpha, -alpha_dot)
    assert np.allclose(flipped.xi, -base.xi, atol=1e-8)
    # Force balance holds at the solution, and not at a perturbed one.
    w = balance.body_wrench(PLASTIC, alpha, alpha_dot, base.xi)
    assert np.abs(w).max() < 1e-9
    w_off = balance.body_wrench(PLASTIC, alpha, alpha_dot, base.xi + [0.01, 0, 0])
    assert np.abs(w_off).max() > 1e-3


def test_quadrature_converges_to_the_closed_form():
    rng = np.random.default_rng(6)
    alpha = rng.uniform(-2, 2, (40, 2))
    theta = rng.uniform(0, 2 * np.pi, 40)
    alpha_dot = np.c_[np.cos(theta), np.sin(theta)]
    exact = balance.solve_body_velocity(PLASTIC, alpha, alpha_dot).xi
    coarse, fine = (balance.solve_body_velocity(PLASTIC, alpha, alpha_dot, Quadrature("midpoint", n)).xi
                    for n in (100, 200))
    scale = np.abs(exact).max()
    assert np.abs(fine - coarse).max() / scale < 5e-3  # doubling the elements changes xi by < 0.5 %
    assert np.abs(fine - exact).max() < np.abs(coarse - exact).max()
    assert np.abs(fine - exact).max() / scale < 1e-3


def test_regularisation_does_not_matter():
    rng = np.random.default_rng(7)
    alpha = rng.uniform(-2.5, 2.5, (200, 2))
    theta = rng.uniform(0, 2 * np.pi, 200)
    alpha_dot = np.c_[np.cos(theta), np.sin(theta)]
    a, b = (balance.solve_body_velocity(PLASTIC, alpha, alpha_dot, Quadrature(regularisation=r)).xi
            for r in (1e-5, 1e-6))
    assert np.abs(a - b).max() / np.abs(b).max() < 2e-3


def test_law_files_round_trip_and_bad_files_are_named(tmp_path):
    path = laws.write_law(PLASTIC, tmp_path / "p.json")
    assert laws.load_law(str(path)) == PLASTIC
    table = laws.Tabulated(psi=(0.0, 0.8, np.pi / 2), F_par_table=(1.0, 0.7, 0.1), F_perp_table=(0.0, 1.5, 2.0),
                           name="t", provenance="test")
    assert laws.load_law(str(laws.write_law(table, tmp_path / "t.json"))) == table
    multi = {"format": "sandswim-law/1", "kind": "tabulated", "units": "N/m", "provenance": "x",
             "tables": [{"speed": s, "psi": [0, 1.5707963], "F_par": [s, 0], "F_perp": [0, 2 * s]}
                        for s in (0.01, 0.04, 0.1)]}
    (tmp_path / "m.json").write_text(json.dumps(multi))
    assert laws.load_law(str(tmp_path / "m.json")).speed == 0.04
    assert laws.load_law(str(tmp_path / "m.json"), speed=0.1).F_par(0.0) == pytest.approx(0.1)
    cases = {"{": "unreadable", json.dumps({"kind": "maladen", "C_S": 1}): "C_F",
             json.dumps({"kind": "maladen", "C_S": -1, "C_F": 1, "C_L": 0, "gamma": 1}): "C_S",
             json.dumps({"kind": "maladen", "C_S": 1, "C_F": float("nan"), "C_L": 0, "gamma": 1}): "C_F",
             json.dumps({"kind": "spline"}): "kind",
             json.dumps({"kind": "tabulated", "psi": [0, 2.0], "F_par": [1, 0], "F_perp": [0, 1]}): "psi"}
    for text, word in cases.items():
        (tmp_path / "bad.json").write_text(text)
        with pytest.raises(laws.LawError, match=word):
            laws.load_law(str(tmp_path / "bad.json"))
    with pytest.raises(laws.LawError, match="unknown law"):
        laws.load_law("sand-9mm")


def test_tabulated_law_reproduces_the_maladen_law_it_samples():
    psi = np.linspace(0, np.pi / 2, 181)
    table = laws.Tabulated(psi=tuple(psi), F_par_table=tuple(PLASTIC.F_par(psi)),
                           F_perp_table=tuple(PLASTIC.F_perp(psi)))
    rng = np.random.default_rng(8)
    alpha = rng.uniform(-1.5, 1.5, (20, 2))
    theta = rng.uniform(0, 2 * np.pi, 20)
    alpha_dot = np.c_[np.cos(theta), np.sin(theta)]
    ref = balance.solve_body_velocity(PLASTIC, alpha, alpha_dot).xi
    tab = balance.solve_body_velocity(table, alpha, alpha_dot, Quadrature("midpoint", 400)).xi
    assert np.abs(tab - ref).max() / np.abs(ref).max() < 5e-3
