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


def test_shipped_configs_are_valid():
    from pathlib import Path
    configs = sorted(Path(__file__).resolve().parents[1].joinpath("configs").glob("*.toml"))
    assert configs, "configs/ holds the shipped configurations"
    for path in configs:
        if path.name.startswith(("ci_", "quickstart", "swim", "drag")):
            load_config(path)
