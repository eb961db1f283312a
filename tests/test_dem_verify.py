"""The verification suite (dem.verify): every check must pass; the heavy ones are opt-in (--run-slow)."""

import pytest



def _assert_all_pass(results, expected_count=None):
    assert results, "no results"
    if expected_count is not None:
        assert len(results) == expected_count
    for res in results:
        assert set(res) >= {"name", "measured", "expected", "tolerance", "unit", "passed"}
        assert res["passed"], res


@pytest.mark.parametrize("kind, count", [("pp", 3), ("pw", 3), ("box", 4)])
def test_hertz_impacts(taichi_runtime, kind, count):
    from dem.verify import check_hertz
    _assert_all_pass(check_hertz(kind), count)


def test_restitution_at_three_speeds(taichi_runtime):
    from dem.verify import check_restitution
    _assert_all_pass(check_restitution(restitutions=(0.5,)), 6)


@pytest.mark.slow
def test_restitution_full_sweep(taichi_runtime):
    from dem.verify import check_restitution
    _assert_all_pass(check_restitution(), 24)


def test_goldman_restitution_vs_speed_against_an_ode_solve(taichi_runtime):
    """The engine's Goldman impacts against scipy's solve_ivp of the same law (not its NumPy twin); the law's
    restitution depends on speed, so the three speeds test three different numbers."""
    from dem.verify import check_goldman, goldman_restitution_ode
    results = check_goldman()
    _assert_all_pass(results, 3)
    expected = [r["expected"] for r in results]
    assert expected[0] > expected[1] + 0.05 > expected[2] + 0.1        # e falls with the impact speed
    # the ODE itself: no damping gives e = 1, more damping less
    assert goldman_restitution_ode(0.1, g_n=0.0) == pytest.approx(1.0, abs=1e-6)
    assert goldman_restitution_ode(0.1, g_n=200.0) < goldman_restitution_ode(0.1)


def test_oblique_impact(taichi_runtime):
    from dem.verify import check_oblique
    _assert_all_pass(check_oblique(), 2)


def test_incline_roll_and_slide(taichi_runtime):
    from dem.verify import check_incline
    _assert_all_pass(check_incline(), 2)


def test_mindlin_sticks_where_nohistory_creeps(taichi_runtime):
    from dem.verify import check_mindlin
    _assert_all_pass(check_mindlin(), 2)


def test_momentum_conservation(taichi_runtime):
    from dem.verify import check_momentum
    _assert_all_pass(check_momentum(), 2)


def test_energy_conservation(taichi_runtime):
    from dem.verify import check_energy
    _assert_all_pass(check_energy(), 1)


def test_checks_can_fail(taichi_runtime):
    """A wrong expectation is reported as a failure (the harness is not vacuous)."""
    from dem.verify import _result
    assert not _result("x", 1.05, 1.0, 0.02, "m")["passed"]
    assert not _result("x", float("nan"), 1.0, 0.02, "m")["passed"]
    assert _result("x", 1.01, 1.0, 0.02, "m")["passed"]


def test_run_checks_only_selects(taichi_runtime):
    from dem.verify import run_checks
    results = run_checks(only="hertz_pw")
    assert {r["name"] for r in results} == {"hertz_pw_peak_overlap", "hertz_pw_peak_force", "hertz_pw_contact_time"}


@pytest.mark.slow
def test_packing_fraction(taichi_runtime):
    from dem.verify import check_packing
    _assert_all_pass(check_packing())


def test_cli_verify_prints_only_json_lines_and_exits_zero():
    """`sandswim verify --json`: one JSON object per check on stdout (Taichi's banners go elsewhere)."""
    import json
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "validation.cli", "verify", "--json", "--only", "hertz_pw"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert len(rows) >= 3 and all(row["passed"] for row in rows)
    assert {"name", "measured", "expected", "tolerance", "passed"} <= set(rows[0])


def test_cli_verify_fixed_point_runs_the_checks_with_fixed_point_sums():
    """`sandswim verify --fixed-point`: the momentum checks pass with the engines summing in fixed point, and the
    cluster's linear-momentum drift differs from the default's (other sums: the flag reached the engines)."""
    import json
    import subprocess
    import sys

    rows = {}
    for flag in ([], ["--fixed-point"]):
        r = subprocess.run([sys.executable, "-m", "validation.cli", "verify", "--json", "--only", "momentum", *flag],
                           capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]
        rows[bool(flag)] = {row["name"]: row for row in map(json.loads, r.stdout.splitlines())}
    for mode in rows.values():
        assert mode and all(row["passed"] for row in mode.values())
    assert rows[True]["momentum_linear"]["measured"] != rows[False]["momentum_linear"]["measured"]
