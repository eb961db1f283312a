"""DEM drag calibration: the Maladen fit (synthetic data from known laws), end-face separation, steady averages,
set-up checks, and one drag run in the CI-size bed (configs/drag_ci.toml) whose files the RFT side accepts."""

import json
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from rft_model.calibrate import fit_maladen, maladen_components, r_squared, separate_end_force
from rft_model.laws import Maladen, Tabulated, load_law
from validation.config import load_config
from validation.runs.drag import DragSetupError, check_drag, inertial_number, steady_mean

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
PSI = np.radians(np.arange(0.0, 91.0, 15.0))


# ------------------------------------------------------------------------------------------- the fit (no DEM)
@pytest.mark.parametrize("coefs", [(7.70, 2.79, -2.03, 1.57),       # glass-3mm
                                   (1.0, 0.436, -0.215, 1.55),      # plastic-6mm
                                   (42.16, 1.87, -1.58, 0.088),     # Hatton-lab "head" coefficients
                                   (30.0, 10.0, 5.0, 4.0)])         # C_L > 0, steep F_perp
def test_fit_maladen_recovers_a_known_law(coefs):
    fp, fn = maladen_components(PSI, *coefs)
    law, r2 = fit_maladen(PSI, fp, fn)
    assert isinstance(law, Maladen)
    np.testing.assert_allclose([law.C_S, law.C_F, law.C_L, law.gamma], coefs, rtol=1e-6, atol=1e-8 * coefs[0])
    assert r2["F_par"] > 1 - 1e-10 and r2["F_perp"] > 1 - 1e-10 and r2["combined"] > 1 - 1e-10


def test_fit_maladen_with_noise_stays_close_and_r2_drops():
    coefs = (7.70, 2.79, -2.03, 1.57)
    fp, fn = maladen_components(PSI, *coefs)
    rng = np.random.default_rng(3)
    noise = 0.02 * fn.max()
    law, r2 = fit_maladen(PSI, fp + noise * rng.normal(size=PSI.size), fn + noise * rng.normal(size=PSI.size),
                          sigma_par=np.full(PSI.size, noise), sigma_perp=np.full(PSI.size, noise))
    grid = np.linspace(0, np.pi / 2, 50)
    truth = Maladen(*coefs)
    assert np.max(np.abs(law.F_perp(grid) - truth.F_perp(grid))) < 4 * noise
    assert np.max(np.abs(law.F_par(grid) - truth.F_par(grid))) < 4 * noise
    assert 0.95 < r2["combined"] < 1.0


def test_fit_maladen_keeps_the_constraints():
    # data that would want a negative F_perp coefficient and negative drag along the axis
    fp = -np.cos(PSI)
    fn = -np.sin(PSI)
    law, r2 = fit_maladen(PSI, fp, fn)
    assert law.C_S > 0 and law.gamma > 0 and law.C_F + law.C_L > 0
    assert r2["combined"] < 0.5


def test_fit_maladen_rejects_bad_input():
    with pytest.raises(ValueError, match="3 distinct angles"):
        fit_maladen(PSI[:2], [1, 1], [0, 1])
    with pytest.raises(ValueError, match="equal lengths"):
        fit_maladen(PSI, np.ones(3), np.ones(PSI.size))
    with pytest.raises(ValueError, match=r"\[0, pi/2\]"):
        fit_maladen(PSI + 1.0, np.ones(PSI.size), np.ones(PSI.size))


def test_r_squared_definition():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert r_squared(y, y) == 1.0
    assert r_squared(y, np.full(4, y.mean())) == 0.0


def test_separate_end_force_recovers_side_and_end_parts():
    f_side = np.array([10.0, 20.0, 30.0])
    f_end = np.array([2.0, 1.0, 0.0])
    lengths = np.array([0.1, 0.2, 0.3])
    forces = f_side[None, :] * lengths[:, None] + f_end[None, :]
    f, e, se_f, se_e = separate_end_force(lengths, forces, np.full_like(forces, 0.1))
    np.testing.assert_allclose(f, f_side)
    np.testing.assert_allclose(e, f_end, atol=1e-12)
    # two lengths, errors propagated: F_end = (L2 F1 - L1 F2) / (L2 - L1)
    f, e, se_f, se_e = separate_end_force([0.1, 0.2], [[1.0], [1.5]], [[0.1], [0.1]])
    np.testing.assert_allclose([f[0], e[0]], [5.0, 0.5])
    np.testing.assert_allclose(se_f[0], math.hypot(0.1, 0.1) / 0.1)
    np.testing.assert_allclose(se_e[0], math.hypot(0.2 * 0.1, 0.1 * 0.1) / 0.1)
    with pytest.raises(ValueError, match="two different lengths"):
        separate_end_force([0.1, 0.1], [[1.0], [1.0]])


def test_steady_mean_uses_the_window_and_block_errors():
    rng = np.random.default_rng(0)
    n = 40000
    travelled = np.linspace(0, 1.0, n)
    values = np.where(travelled[:, None] < 1 / 3, 100.0, 5.0) + rng.normal(size=(n, 1))  # transient excluded
    mean, se = steady_mean(values, travelled, 1.0, 1 / 3, 8)
    window = int(np.sum(travelled >= 1 / 3))
    assert abs(mean[0] - 5.0) < 5 / math.sqrt(window)
    # white noise: the block error estimates sigma / sqrt(n) (to within its own sampling scatter)
    assert 0.4 < se[0] * math.sqrt(window) < 1.6
    with pytest.raises(ValueError, match="error_blocks"):
        steady_mean(values[:5], travelled[:5], 1.0, 0.0, 8)


def test_check_drag_refuses_a_link_that_reaches_a_wall():
    cfg = load_config(CONFIGS / "drag_ci.toml")
    check_drag(cfg)  # the shipped CI config fits
    with pytest.raises(DragSetupError, match="bed.width"):
        check_drag(load_config(CONFIGS / "drag_ci.toml", {"drag": {"travel": 0.08}}))
    with pytest.raises(DragSetupError, match="bed.length"):
        check_drag(load_config(CONFIGS / "drag_ci.toml", {"drag": {"lengths_in_links": [1.0, 2.5]}}))


def test_drag_config_fields_are_validated():
    from validation.config import ConfigError
    with pytest.raises(ConfigError, match="drag.steady_start"):
        load_config(None, {"drag": {"steady_start": 1.0}})
    with pytest.raises(ConfigError, match="drag.error_blocks"):
        load_config(None, {"drag": {"error_blocks": 1}})


def test_inertial_number_closed_form():
    cfg = load_config(None)  # the paper's link: centre 5.5 + 2.7 cm deep
    z = 0.055 + 0.027
    expected = 0.04 / math.sqrt(0.6 * 9.81 * z)
    assert inertial_number([0.04], cfg, 0.6)[0] == pytest.approx(expected, rel=1e-12)


# ------------------------------------------------------------------------------------ one drag in the CI bed
@pytest.fixture(scope="module")
def ci_drag(taichi_runtime, tmp_path_factory):
    from validation.runs.drag import run_drag
    cfg = load_config(CONFIGS / "drag_ci.toml")
    out = tmp_path_factory.mktemp("drag_out")
    cache = tmp_path_factory.mktemp("drag_beds")
    summary = run_drag(cfg, out, cache=cache, progress=False)
    return cfg, out, cache, summary


def test_ci_drag_perpendicular_exceeds_parallel(ci_drag):
    _, out, _, summary = ci_drag
    with h5py.File(out / "drag.h5") as h5:
        psi = h5["psi"][()]
        fp, fn = h5["F_par"][0, 0], h5["F_perp"][0, 0]
        se_fp, se_fn = h5["se_F_par"][0, 0], h5["se_F_perp"][0, 0]
        assert h5["F_par"].attrs["units"] == "N" and h5["F_par_per_length"].attrs["units"] == "N/m"
        assert json.loads(h5.attrs["config"])["drag"]["travel"] == 0.02
        assert h5.attrs["inertial_number"][0] > 0
        assert "F_par" in h5.attrs["conventions"]
        np.testing.assert_allclose(h5["F_par_per_length"][0], h5["F_par"][0] / 0.06)
    i0, i90 = int(np.argmin(psi)), int(np.argmax(psi))
    assert fn[i90] > fp[i0] > 0
    assert np.all(se_fp > 0) and np.all(se_fn > 0)
    # symmetry: no force along the axis when moving across it, none across it when moving along it
    assert abs(fp[i90]) < 0.2 * fp[i0] and abs(fn[i0]) < 0.2 * fn[i90]
    assert summary["per_speed"][0]["F_perp_90_over_F_par_0"] > 1.0
    json.dumps(summary)  # the CLI prints it


def test_ci_drag_files_are_law_files_rft_can_use(ci_drag):
    from rft_model.connection import fit_connection
    _, out, _, _ = ci_drag
    for name, kind in (("drag_law.json", Maladen), ("drag_law_tabulated.json", Tabulated)):
        law = load_law(str(out / name))
        assert isinstance(law, kind) and "digest" in law.provenance and "end faces" in law.provenance
        grid = np.linspace(-1.5, 1.5, 5)
        conn = fit_connection(law, grid, grid, directions=8)
        assert conn.A.shape == (5, 5, 3, 2) and np.all(np.isfinite(conn.A)) and conn.n_unconverged == 0
        # the straight swimmer: no net x from symmetric shape change, theta row antisymmetric (as for any law)
        np.testing.assert_allclose(conn.A[2, 2, 2, 0], -conn.A[2, 2, 2, 1], rtol=1e-6)
    doc = json.loads((out / "drag_law.json").read_text())
    assert doc["kind"] == "maladen" and doc["r2"]["combined"] > 0.5 and "N/m" in doc["units"]
    assert (out / "drag_law.png").stat().st_size > 0
    assert (out / "drag_summary.json").exists()


def test_ci_drag_faces_sum_to_the_link_force(ci_drag):
    """A real drag: the six faces' forces sum to the link force at every saved point and in the means; the
    leading end face carries compression, the trailing one less than at rest; v2 law file written."""
    _, out, _, summary = ci_drag
    with h5py.File(out / "drag.h5") as h5:
        g = h5["faces"]
        assert g["face_force"].attrs["units"].startswith("N (world")
        total = np.stack([-h5["F_par"][()], -h5["F_perp"][()], h5["F_lift"][()]], axis=-1)
        np.testing.assert_allclose(g["face_force"][()].sum(axis=3), total, rtol=1e-9,
                                   atol=1e-9 * np.abs(total).max())
        for name in h5["series"]:
            ser = h5["series"][name]
            np.testing.assert_allclose(ser["face_force"][()].sum(axis=1), ser["force"][()], rtol=1e-9,
                                       atol=1e-9 * np.abs(ser["force"][()]).max())
            np.testing.assert_array_equal(ser["face_force_link"][()], ser["face_force"][()])  # unrotated link
        psi = h5["psi"][()]
        i0 = int(np.argmin(psi))
        assert g["N_leading"][0, 0, i0] > 0 > g["N_trailing"][0, 0, i0]
        # along the axis at psi = 0 the end faces push back, and the long faces drag too
        assert g["end_F_par"][0, 0, i0] > 0 and g["long_F_par"][0, 0, i0] > 0
    faces = summary["faces"]
    assert faces["available"] and faces["closure_max_relative"] < 1e-9
    assert 0 < faces["split"]["end_share_F_par"][i0] < 1
    assert (out / "drag_law_v2.json").exists()


def test_ci_drag_resumes_from_finished_parts(ci_drag, tmp_path, monkeypatch):
    """Every part on disk (as a clone of the committed results/ has them): no settling, no burial, no DEM
    stepping, and the same law, setup records and bed numbers as the run that did the work."""
    import shutil

    from validation.runs import drag, medium
    cfg, out, _, summary = ci_drag
    assert summary["bed_source"] in ("settled", "cache")

    def no_dem(*args, **kwargs):
        raise AssertionError("DEM work although every part is on disk")

    for name in ("settled_bed", "bury"):
        monkeypatch.setattr(medium, name, no_dem)
    monkeypatch.setattr(drag, "drag_once", no_dem)
    clone = tmp_path / "clone"
    shutil.copytree(out / "parts", clone / "parts")
    again = drag.run_drag(cfg, clone, cache=False, progress=False)
    assert again["law_F_par"] == summary["law_F_par"] and again["law_F_perp"] == summary["law_F_perp"]
    assert again["setup"] == summary["setup"] and len(again["setup"]) == len(cfg.drag.lengths_in_links)
    assert again["bed_source"] == "parts"
    for key in ("surface_height", "packing_fraction", "n_bed_particles"):
        assert again[key] == summary[key]
    assert (json.loads((clone / "drag_law.json").read_text())["C_S"]
            == json.loads((out / "drag_law.json").read_text())["C_S"])


@pytest.mark.slow
def test_small_config_drag_law_shape(taichi_runtime, tmp_path):
    """The small config (minutes): F_perp(90) well above F_par(0), F_perp near its max by 45 deg, a good fit."""
    from validation.runs.drag import run_drag
    cfg = load_config(CONFIGS / "drag_small.toml")
    summary = run_drag(cfg, tmp_path / "out", cache=tmp_path / "beds", progress=False)
    s = summary["per_speed"][0]
    assert s["F_perp_90_over_F_par_0"] > 1.2
    assert s["F_perp_45_over_F_perp_90"] > 0.7
    assert s["fit"]["r2"]["combined"] > 0.9


# --------------------------------------------------------------- the return pass through the wake (issue 11 item 6)
def test_return_record_signs_closed_form():
    """A constant world force pushing along +U opposes the return motion (-U): every component comes out positive,
    F_par = c cos psi, F_perp = c sin psi, with no error and no drift; faces as the same sums."""
    from validation.runs.drag import drag_direction, motion_components, return_record
    cfg = load_config(CONFIGS / "drag_ci.toml")
    psi, c, lift = math.radians(30.0), 2.5, 0.7
    n = 240
    t = np.arange(1, n + 1) * 1e-3
    force = np.tile(c * drag_direction(psi) + [0.0, 0.0, lift], (n, 1))
    faces = np.zeros((n, 6, 3))
    faces[:, 1] = 0.25 * force            # the +x end face
    faces[:, 3] = 0.75 * force            # the +y side
    rec = return_record({"time": t, "travelled": 0.1 * t, "force": force, "face_force": faces}, cfg.drag)
    np.testing.assert_allclose(rec["ret_mean"], [c * math.cos(psi), c * math.sin(psi), lift], rtol=1e-12)
    np.testing.assert_allclose(rec["ret_se"], 0.0, atol=1e-12)
    np.testing.assert_allclose(rec["ret_drift"], 0.0, atol=1e-12)
    np.testing.assert_allclose(rec["ret_group_mean"], [0.75 * force[0], 0.25 * force[0]], rtol=1e-12)
    # the first pass's convention is the opposite one: the same force would be a negative (pushing) drag there
    np.testing.assert_allclose(motion_components(force[0]), [-c * math.cos(psi), -c * math.sin(psi), lift])


def _with_wake(measured, factors=(0.5, 0.8, 1.2), face_factor=0.8):
    """The fake drag plus a return pass whose components are ``factors`` x the first's (sign-corrected), and whose
    long and end faces carry ``face_factor`` x the first pass's (world forces of the opposite motion)."""
    first = np.stack([measured["mean"][c] for c in ("F_par", "F_perp", "F_lift")], axis=-1)
    g = measured["faces"]["group_mean"]                        # (K, S, A, 2, 3) world, first pass
    mirrored = face_factor * np.stack([-g[..., 0], -g[..., 1], g[..., 2]], axis=-1)  # opposes the return
    return {**measured, "wake": {"mean": first * np.asarray(factors), "se": np.full(first.shape, 1e-4),
                                 "drift": np.zeros(first.shape), "group_mean": mirrored,
                                 "group_se": np.full(g.shape, 1e-4)}}


def test_wake_analysis_ratios_and_files(tmp_path):
    """Known return / first ratios come back per component and for the horizontal magnitude (closed form); the
    face split of the return is the first's x face_factor; with the option off every other output is the same."""
    from test_drag_faces import fake_measured
    from validation.runs.drag import analyse_and_write, read_drag
    cfg = load_config(CONFIGS / "drag_ci_small_link.toml", {"drag": {"angles_deg": [0.0, 30.0, 60.0, 90.0]}})
    measured = fake_measured(cfg)
    for name in ("off", "on"):
        (tmp_path / name).mkdir()
    off = analyse_and_write(cfg, tmp_path / "off", {**measured, "wake": None})
    on = analyse_and_write(cfg, tmp_path / "on", _with_wake(measured))
    w = on["wake"]
    assert w["return_pass"] and w["faces"] and len(w["cases"]) == 4 * len(cfg.drag.speeds) * len(cfg.drag.lengths_in_links)
    for case in w["cases"]:
        r = case["return_over_first"]
        for c, factor in (("F_par", 0.5), ("F_perp", 0.8), ("F_lift", 1.2)):
            if case["first"][c] == 0:  # F_perp at psi = 0: no ratio
                assert math.isnan(r[c])
            else:
                assert r[c] == pytest.approx(factor, rel=1e-12)
        a, b = case["first"]["F_par"], case["first"]["F_perp"]
        assert r["horizontal"] == pytest.approx(math.hypot(0.5 * a, 0.8 * b) / math.hypot(a, b), rel=1e-12)
        for part in ("long", "end"):
            for c in ("F_par", "F_perp", "F_lift"):
                assert case["faces"][f"{part}_return"][c] == pytest.approx(0.8 * case["faces"][f"{part}_first"][c],
                                                                           rel=1e-12, abs=1e-12)
    assert w["ratio_horizontal_min"] <= w["ratio_horizontal_mean"] <= w["ratio_horizontal_max"]
    data = read_drag(tmp_path / "on" / "drag.h5")
    shape = (len(cfg.drag.lengths_in_links), len(cfg.drag.speeds), 4)
    assert data["wake"]["F_perp"].shape == shape and data["wake"]["ratio_horizontal"].shape == shape
    with h5py.File(tmp_path / "on" / "drag.h5") as h5:
        assert h5["wake/F_par"].attrs["units"].startswith("N") and h5["wake/ratio_F_par"].attrs["units"][0] == "1"
        assert "opposing" in h5["wake"].attrs["conventions"]
    assert (tmp_path / "on" / "drag_wake.png").stat().st_size > 0
    # the summary names its files relative to its own folder (the same in any checkout), and they are there
    written = json.loads((tmp_path / "on" / "drag_summary.json").read_text())["files"]
    assert written["wake_figure"] == "drag_wake.png" and written["h5"] == "drag.h5"
    assert all((tmp_path / "on" / f).is_file() for f in on["files"].values())
    assert "wake" not in read_drag(tmp_path / "off" / "drag.h5") and not (tmp_path / "off" / "drag_wake.png").exists()
    # the first pass's analysis does not see the return pass
    strip = {k: v for k, v in on.items() if k not in ("wake", "files")}
    same = {k: v for k, v in off.items() if k != "files"}
    assert json.dumps(strip, sort_keys=True) == json.dumps(same, sort_keys=True) and "wake" not in off  # NaN-safe


def test_return_pass_key_and_drag_digest():
    import dem.version
    from validation.config import ConfigError
    with pytest.raises(ConfigError, match="drag.return_pass"):
        load_config(None, {"drag": {"return_pass": "yes"}})
    with pytest.raises(ConfigError, match="drag.return_pass"):
        load_config(None, {"drag": {"return_pass": 1}})
    base = load_config(CONFIGS / "drag_ci.toml")
    off = load_config(CONFIGS / "drag_ci.toml", {"drag": {"return_pass": False}})
    on = load_config(CONFIGS / "drag_ci.toml", {"drag": {"return_pass": True}})
    assert off.drag_digest() == base.drag_digest() != on.drag_digest()
    assert on.digest() == base.digest()  # a swim does not drag
    if dem.version.ENGINE_VERSION == "4":  # the digests of this engine before the key existed (commit e915e18)
        assert base.drag_digest() == "c5584305c2902791"
        assert load_config(CONFIGS / "drag_ci_small_link.toml").drag_digest() == "41203a0b34e48b34"


@pytest.fixture(scope="module")
def wake_drags(taichi_runtime, tmp_path_factory):
    """One short drag across the link (psi = 90 deg, 1 cm) in the CI bed, with and without the return pass."""
    from validation.runs.drag import run_drag
    out = tmp_path_factory.mktemp("wake")
    drag = {"angles_deg": [90.0], "travel": 0.01}
    runs = {}
    for name, extra in (("off", {}), ("on", {"return_pass": True})):
        cfg = load_config(CONFIGS / "drag_ci.toml", {"drag": {**drag, **extra}})
        runs[name] = (cfg, run_drag(cfg, out / name, cache=True, progress=False), out / name / "drag.h5")
    return runs


def test_return_pass_leaves_the_first_pass_bitwise_unchanged(wake_drags):
    (cfg_off, off, h5_off), (_, on, h5_on) = wake_drags["off"], wake_drags["on"]
    assert "wake" not in off and "wake" in on
    assert off["config_digest"] == cfg_off.drag_digest() == load_config(
        CONFIGS / "drag_ci.toml", {"drag": {"angles_deg": [90.0], "travel": 0.01}}).drag_digest()
    assert on["config_digest"] != off["config_digest"]
    with h5py.File(h5_off) as a, h5py.File(h5_on) as b:
        for name in ("F_par", "F_perp", "F_lift", "se_F_par", "se_F_perp", "se_F_lift", "drift_F_perp",
                     "law_F_perp", "series/L0_U0_A0/force"):
            assert np.array_equal(a[name][()], b[name][()]), name
        if "faces" in a:
            assert np.array_equal(a["faces/face_force"][()], b["faces/face_force"][()])
            ret = b["wake/face_force_return"][()]                       # the six faces sum to the return's force
            total = np.stack([b["wake/F_par"][()], b["wake/F_perp"][()], b["wake/F_lift"][()]], axis=-1)
            np.testing.assert_allclose(ret.sum(axis=3), total, rtol=1e-9, atol=1e-9 * np.abs(total).max())
        assert "wake" not in a and "return_force" not in a["series/L0_U0_A0"]


def test_return_pass_force_opposes_the_return_motion(wake_drags):
    """Independent of the sign convention: the raw world force of the return's steady window, dotted with the
    return velocity -U e, is negative (the bed resists), and the reported F_perp is that force's magnitude along
    -e (both passes' drags positive)."""
    from validation.runs.drag import drag_direction
    cfg, on, h5_on = wake_drags["on"]
    case = on["wake"]["cases"][0]
    with h5py.File(h5_on) as h5:
        ser = h5["series/L0_U0_A0"]
        force, travelled = ser["return_force"][()], ser["return_travelled"][()]
        assert np.isclose(travelled[-1], cfg.drag.travel, rtol=0.05)
        window = force[travelled >= cfg.drag.steady_start * cfg.drag.travel]
        along_return = window @ -drag_direction(math.pi / 2)
        assert along_return.mean() < 0
        assert case["return"]["F_perp"] > 0 and case["first"]["F_perp"] > 0
        assert case["return"]["F_perp"] == pytest.approx(-along_return.mean(), rel=0.1)
        np.testing.assert_array_equal(h5["wake/first_F_perp"][()], h5["F_perp"][()])
    assert case["first"]["F_perp"] == on["per_speed"][0]["F_perp_90"] * cfg.robot.link_length
    assert 0 < case["return_over_first"]["horizontal"] < 5


def test_mobilization_travel_of_an_exponential_rise_is_its_closed_form():
    """|F|(s) = F_inf (1 - exp(-s / lam)) reaches the fraction q of F_inf at s = -lam ln(1 - q); a series that
    never gets there gives NaN. Direction-free: the force points along psi = 30 deg."""
    from validation.runs.drag import mobilization_travel
    lam, f_inf = 0.004, 7.0
    s = np.linspace(0.0, 0.04, 40001)
    mag = f_inf * (1.0 - np.exp(-s / lam))
    force = np.stack([mag * np.cos(0.5236), mag * np.sin(0.5236), np.full_like(s, 3.0)], axis=1)
    got = mobilization_travel(s, force, f_inf, fractions=(0.5, 0.9))
    np.testing.assert_allclose(got, [lam * np.log(2.0), lam * np.log(10.0)], atol=2e-6)
    assert np.isnan(mobilization_travel(s, force, 2.0 * f_inf, fractions=(0.9,))[0])
