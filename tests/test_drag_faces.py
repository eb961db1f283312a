"""Per-face drag forces and the face-split calibration (issue 10 items 1 and 3).

A fake drag: synthetic per-face forces built from a known side law (per length, carried by the four long faces) and a
known end-face law (per face area, leading and trailing, in excess of an at-rest pressure), through the same
analysis and writers ``sandswim drag`` uses. The fits must recover both laws, the two-length difference must find
the end faces, and the files must be law files the RFT reads. The faces helpers are checked against closed forms.
"""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from rft_model.laws import EndFaceMaladen, FaceCoefficients, LawWithEndFaces, Maladen, load_law
from validation.config import load_config
from validation.runs import faces as F

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

SIDE = Maladen(C_S=60.0, C_F=20.0, C_L=-6.0, gamma=2.2)                       # N/m
FACE = EndFaceMaladen(leading=FaceCoefficients(C_S=3000.0, C_F=500.0, C_L=-200.0, gamma=3.0),
                      trailing=FaceCoefficients(C_S=900.0, C_F=380.0, C_L=-80.0, gamma=1.4))  # N/m^2
REST_PRESSURE = 450.0  # Pa on every vertical face at rest
LONG_SHARES = (0.3, 0.4, 0.2, 0.1)  # how the long faces split the side force: -y, +y, bottom, top


# ------------------------------------------------------------------------------------------------ helpers
def test_link_axes_projection_closed_form():
    h = 0.7
    rot = np.array([[np.cos(h), -np.sin(h), 0.0], [np.sin(h), np.cos(h), 0.0], [0.0, 0.0, 1.0]])
    force = np.zeros((6, 3))
    force[2] = [np.cos(h), np.sin(h), 0.5]          # along the link, plus vertical
    force[3] = [-np.sin(h), np.cos(h), 0.0]         # across it
    local = F.on_link_axes(force, rot)
    np.testing.assert_allclose(local[2], [1.0, 0.0, 0.5], atol=1e-15)
    np.testing.assert_allclose(local[3], [0.0, 1.0, 0.0], atol=1e-15)
    # batched over links: each link uses its own rotation
    both = F.on_link_axes(np.stack([force, force]), np.stack([rot, np.eye(3)]))
    np.testing.assert_allclose(both[1], force)
    np.testing.assert_allclose(both[0], local)


def test_leading_face_and_phi():
    for deg in (0.0, 30.0, 89.0, 90.0):
        v = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0.0])
        lead, trail = F.leading_end_face(v)
        assert (lead, trail) == (1, 0)
        assert F.face_phi(v, lead) == pytest.approx(np.radians(deg))
        assert F.face_phi(v, trail) == pytest.approx(np.pi - np.radians(deg))
    assert F.leading_end_face([-1.0, 0.2, 0.0]) == (0, 1)


def test_end_face_stress_inverts_the_law_convention():
    # a leading face at phi: force = A (-N n - T sgn(v.e) e); the helper must return (N, T)
    area, phi = 2e-3, 0.6
    v = np.array([np.cos(phi), np.sin(phi), 0.0])
    n, e = F.FACE_NORMALS[1], np.array([0.0, 1.0, 0.0])
    N, T = float(FACE.normal(phi)), float(FACE.tangential(phi))
    got = F.end_face_stress(area * (-N * n - T * e), v, 1, area)
    np.testing.assert_allclose(got, (N, T))
    # and the law's own stress() gives the same force direction (sigma_out, sigma_e) = (-N, -T)
    s_out, s_e = FACE.stress(v @ n, v @ e)
    np.testing.assert_allclose((float(s_out), float(s_e)), (-N, -T))


# ------------------------------------------------------------------------------------------------ fake drag
def fake_faces(cfg, psi, lengths, speeds, side_scale=None, face_scale=None):
    """Face forces (K, S, A, 6, 3) and rest (K, 6, 3) from SIDE and FACE (times side_scale, face_scale (S,) per
    speed: default 1), and the link totals."""
    w, h = cfg.robot.link_width, cfg.robot.link_height
    area = w * h
    K, S, A = len(lengths), len(speeds), len(psi)
    rest = np.zeros((K, 6, 3))
    for k, L in enumerate(lengths):
        rest[k, 0] = [REST_PRESSURE * area, 0, 0]           # pushes the -x face towards +x
        rest[k, 1] = [-REST_PRESSURE * area, 0, 0]
        rest[k, 2] = [0, REST_PRESSURE * L * h, 0]
        rest[k, 3] = [0, -REST_PRESSURE * L * h, 0]
        rest[k, 4] = [0, 0, 3.0 * L]                         # the bed holds the link up, the top is pressed down
        rest[k, 5] = [0, 0, -1.0 * L]
    mean = np.repeat(np.repeat(rest[:, None, None], S, axis=1), A, axis=2).copy()
    side_scale = np.ones(S) if side_scale is None else np.asarray(side_scale, float)
    face_scale = np.ones(S) if face_scale is None else np.asarray(face_scale, float)
    for a, p in enumerate(psi):
        side = np.array([-SIDE.F_par(p), -SIDE.F_perp(p), 0.0])  # per length, opposing the motion
        for k, L in enumerate(lengths):
            for f, share in zip(F.LONG_FACES, LONG_SHARES):
                mean[k, :, a, f] += share * side_scale[:, None] * side * L
            for f, phi in ((1, p), (0, np.pi - p)):          # +x leads at phi = psi, -x trails at pi - psi
                n = F.FACE_NORMALS[f]
                stress = -FACE.normal(phi) * n - FACE.tangential(phi) * np.array([0, 1.0, 0])
                mean[k, :, a, f] += area * face_scale[:, None] * stress
    total = mean.sum(axis=3)
    return mean, rest, total


def fake_measured(cfg, side_scale=None, face_scale=None):
    psi = np.radians(np.asarray(cfg.drag.angles_deg, float))
    speeds = np.asarray(cfg.drag.speeds, float)
    factors = np.asarray(cfg.drag.lengths_in_links, float)
    lengths = factors * cfg.robot.link_length
    mean_f, rest, total = fake_faces(cfg, psi, lengths, speeds, side_scale, face_scale)
    shape = mean_f.shape[:3]
    comps = {"F_par": -total[..., 0], "F_perp": -total[..., 1], "F_lift": total[..., 2]}
    small = {c: np.full(shape, 1e-4) for c in comps}
    series = {}
    for k in range(shape[0]):
        for s in range(shape[1]):
            for a in range(shape[2]):
                t = np.linspace(0.01, 0.2, 20)
                series[(k, s, a)] = {"time": t, "travelled": speeds[s] * t, "force": np.tile(total[k, s, a], (20, 1)),
                                     "torque": np.zeros((20, 3)),
                                     "face_force": np.tile(mean_f[k, s, a], (20, 1, 1))}
    groups = np.stack([mean_f[..., list(F.LONG_FACES), :].sum(-2), mean_f[..., list(F.END_FACES), :].sum(-2)], -2)
    faces = {"mean": mean_f, "se": np.full(mean_f.shape, 1e-4), "rest": rest, "rest_se": np.full(rest.shape, 1e-5),
             "group_mean": groups, "group_se": np.full(groups.shape, 1e-4)}
    return {"psi": psi, "speed": speeds, "length_factor": factors, "mean": comps, "se": small,
            "drag": None, "drift": {c: np.zeros(shape) for c in comps}, "faces": faces, "series": series,
            "overlaps": {key: (0.001, 0.004) for key in series}, "setup": [], "surface_height": 0.04,
            "packing_fraction": 0.6, "bed_source": "parts", "n_bed_particles": 1000, "wall_time_s": 0.0}


@pytest.fixture(scope="module", params=[[1.0], [1.0, 1.5]], ids=["one-length", "two-lengths"])
def fake_drag(request, tmp_path_factory):
    from validation.runs.drag import analyse_and_write
    cfg = load_config(CONFIGS / "drag_ci_small_link.toml",
                      {"drag": {"angles_deg": [0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0],
                                "lengths_in_links": request.param}})
    out = tmp_path_factory.mktemp("fake_drag")
    summary = analyse_and_write(cfg, out, fake_measured(cfg))
    return cfg, out, summary


def test_fake_drag_recovers_the_side_and_end_face_laws(fake_drag):
    cfg, out, summary = fake_drag
    law = load_law(str(out / "drag_law_v2.json"))
    assert isinstance(law, LawWithEndFaces) and law.length_unit == "m" and law.inner_faces == "shielded"
    side = law.side
    np.testing.assert_allclose([side.C_S, side.C_F, side.C_L, side.gamma],
                               [SIDE.C_S, SIDE.C_F, SIDE.C_L, SIDE.gamma], rtol=1e-6)
    for got, want in ((law.end_face.leading, FACE.leading), (law.end_face.trailing, FACE.trailing)):
        np.testing.assert_allclose([got.C_S, got.C_F, got.C_L, got.gamma],
                                   [want.C_S, want.C_F, want.C_L, want.gamma], rtol=1e-6, atol=1e-6)
    # applied to the config's robot: faces w x h in BL, one BL in metres
    bl = 3 * cfg.robot.link_length
    assert law.face_width == pytest.approx(cfg.robot.link_width / bl)
    assert law.face_height == pytest.approx(cfg.robot.link_height / bl)
    assert law.body_length == pytest.approx(bl)
    doc = json.loads((out / "drag_law_v2.json").read_text())
    assert doc["format"] == "sandswim-law/2" and "FACE SPLIT" in doc["provenance"]
    assert doc["r2"]["side"]["combined"] > 1 - 1e-9 and doc["r2"]["end_face"]["normal"] > 1 - 1e-9


def test_fake_drag_split_and_whole_link_law(fake_drag):
    cfg, out, summary = fake_drag
    fs = summary["faces"]
    assert fs["available"] and fs["closure_max_relative"] < 1e-12
    area = cfg.robot.link_width * cfg.robot.link_height
    L = cfg.robot.link_length
    i0 = fs["psi_deg"].index(0.0)
    # independent: at psi = 0 the end faces carry A (N(0) - N(pi)) along the axis, the long faces F_par(0) L
    end0 = area * (float(FACE.normal(0.0)) - float(FACE.normal(np.pi)))
    assert fs["split"]["end_faces_F_par"][i0] == pytest.approx(end0, rel=1e-9)
    assert fs["split"]["long_faces_F_par"][i0] == pytest.approx(SIDE.F_par(0.0) * L, rel=1e-9)
    assert fs["split"]["end_share_F_par"][i0] == pytest.approx(end0 / (end0 + SIDE.F_par(0.0) * L), rel=1e-9)
    # the stresses are in excess of rest: the rest pressure is measured and removed
    assert fs["end_face_stress"]["rest_normal_stress"] == pytest.approx([REST_PRESSURE, REST_PRESSURE])
    np.testing.assert_allclose(fs["end_face_stress"]["N_leading"],
                               FACE.normal(np.radians(fs["psi_deg"])), rtol=1e-9, atol=1e-9)
    whole = load_law(str(out / "drag_law.json"))          # v1, beside the v2 file
    assert isinstance(whole, Maladen)
    if len(cfg.drag.lengths_in_links) == 1:  # the whole-link law folds the faces into F_par: larger than the side's
        assert json.loads((out / "drag_law.json").read_text())["includes_end_faces"] is True
        assert whole.F_par(0.0) > SIDE.F_par(0.0) * 1.2
        assert fs["side_F_perp_90_over_F_par_0"] > fs["whole_F_perp_90_over_F_par_0"]
        assert "two_length_cross_check" not in fs
    else:  # two lengths: the two-length side law is the side law, its end force the end faces'
        np.testing.assert_allclose([whole.C_S, whole.C_F, whole.C_L, whole.gamma],
                                   [SIDE.C_S, SIDE.C_F, SIDE.C_L, SIDE.gamma], rtol=1e-5)
        cc = fs["two_length_cross_check"]
        assert cc["all_within"]
        np.testing.assert_allclose(cc["F_par"]["two_length"], cc["F_par"]["faces"], rtol=1e-6, atol=1e-9)


def test_fake_drag_files(fake_drag):
    cfg, out, summary = fake_drag
    with h5py.File(out / "drag.h5") as h5:
        g = h5["faces"]
        K, S, A = g["N_leading"].shape
        assert g["face_force"].shape == (K, S, A, 6, 3) and "world" in g["face_force"].attrs["units"]
        assert "along the link" in g["face_force_link"].attrs["units"]
        assert g["N_leading"].attrs["units"].startswith("N/m^2") and g["long_F_par_per_length"].attrs["units"] == "N/m"
        assert json.loads(g.attrs["face_names"])[1] == "end_plus_x"
        np.testing.assert_array_equal(g["leading_face"][()], np.ones(A, int))
        ser = h5["series/L0_U0_A0"]
        assert ser["face_force"].shape[1:] == (6, 3) and ser.attrs["leading_face"] == "end_plus_x"
        np.testing.assert_allclose(ser["face_force"][()].sum(axis=1), ser["force"][()], rtol=1e-12)
    assert (out / "drag_law.png").stat().st_size > 0
    json.dumps(summary)


def test_faster_speeds_get_their_own_face_split_law(tmp_path):
    """Two speeds, the faster with the side law x 1.5 and the end faces x 2 (a changed shape, as rate dependence
    would make it): drag_law_v2.json is the slow speed's law (the calibration), drag_law_v2_U0.3.json the fast
    one's. Both forms are linear in C_S, C_F, C_L, so the fast law's coefficients are the scaled ones and gamma is
    unchanged: a closed form for the fit at a speed other than the law speed."""
    from validation.runs.drag import analyse_and_write, v2_law_name
    cfg = load_config(CONFIGS / "drag_ci_small_link.toml",
                      {"drag": {"angles_deg": [0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0], "speeds": [0.04, 0.3],
                                "lengths_in_links": [1.0]}})
    summary = analyse_and_write(cfg, tmp_path, fake_measured(cfg, side_scale=[1.0, 1.5], face_scale=[1.0, 2.0]))
    assert summary["files"]["v2"] == "drag_law_v2.json" and summary["files"]["v2_0.3"] == v2_law_name(0.3)
    for name, side_k, face_k, speed in (("drag_law_v2.json", 1.0, 1.0, 0.04), (v2_law_name(0.3), 1.5, 2.0, 0.3)):
        law = load_law(str(tmp_path / name))
        np.testing.assert_allclose([law.side.C_S, law.side.C_F, law.side.C_L, law.side.gamma],
                                   [side_k * SIDE.C_S, side_k * SIDE.C_F, side_k * SIDE.C_L, SIDE.gamma], rtol=1e-6)
        for got, want in ((law.end_face.leading, FACE.leading), (law.end_face.trailing, FACE.trailing)):
            np.testing.assert_allclose([got.C_S, got.C_F, got.C_L, got.gamma],
                                       [face_k * want.C_S, face_k * want.C_F, face_k * want.C_L, want.gamma],
                                       rtol=1e-6, atol=1e-6)
        doc = json.loads((tmp_path / name).read_text())
        assert doc["speed"] == speed and f"U = {speed:g} m/s" in doc["provenance"]
    assert json.loads((tmp_path / v2_law_name(0.3)).read_text())["name"].endswith("-U0.3")


def test_fake_drag_v2_law_runs_in_the_rft(fake_drag):
    from rft_model.connection import fit_connection
    cfg, out, _ = fake_drag
    law = load_law(str(out / "drag_law_v2.json"))
    grid = np.linspace(-1.0, 1.0, 3)
    conn = fit_connection(law, grid, grid, directions=8)
    assert np.all(np.isfinite(conn.A)) and conn.n_unconverged == 0


def test_fake_drag_whole_link_law_is_the_reference_links(fake_drag):
    """The summary's whole-link law is the Maladen fit of the reference link's force / length (end faces folded in),
    for one or two lengths: the same fit of the laws' one-link forces computed here directly."""
    from rft_model.calibrate import fit_maladen
    cfg, out, summary = fake_drag
    L, area = cfg.robot.link_length, cfg.robot.link_width * cfg.robot.link_height
    psi = np.radians(summary["faces"]["psi_deg"])
    # one link: sides F L, faces A (N(psi) - N(pi - psi)) along the axis and A (T(psi) + T(pi - psi)) across it
    f_par = SIDE.F_par(psi) + area * (FACE.normal(psi) - FACE.normal(np.pi - psi)) / L
    f_perp = SIDE.F_perp(psi) + area * (FACE.tangential(psi) + FACE.tangential(np.pi - psi)) / L
    np.testing.assert_allclose(np.asarray(summary["faces"]["split"]["total_F_par"]) / L, f_par, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(summary["faces"]["split"]["total_F_perp"]) / L, f_perp, rtol=1e-9,
                               atol=1e-9)
    ref, _ = fit_maladen(psi, f_par, f_perp)
    whole = summary["faces"]["whole_link_law"]
    np.testing.assert_allclose([whole[k] for k in ("C_S", "C_F", "C_L", "gamma")],
                               [ref.C_S, ref.C_F, ref.C_L, ref.gamma], rtol=1e-6)
    if len(cfg.drag.lengths_in_links) > 1:
        two = summary["faces"]["two_length_side_law"]
        assert two["C_F"] + two["C_L"] == pytest.approx(SIDE.F_par(0.0), rel=1e-5)
