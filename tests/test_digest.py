"""Run and drag digests: they change exactly when the DEM result can change (issue 8, section 3)."""

import pytest

import dem.version
from validation.config import load_config, parse_overrides


def cfg(*overrides):
    return load_config(overrides=parse_overrides(list(overrides)))


BASE = cfg()


@pytest.mark.parametrize("override", ["rft.law='glass-3mm'", "rft.frame='optimal'", "run.threads=7",
                                      "run.checkpoint_every=123", "drag.travel=0.05", "drag.angles_deg=[0, 90]"])
def test_the_run_digest_ignores_what_does_not_change_the_trajectory(override):
    assert cfg(override).digest() == BASE.digest()


def with_arch(c, arch):  # not validated: whether the arch exists on this machine is not the point here
    return c.model_copy(update={"run": c.run.model_copy(update={"arch": arch})})


def test_both_digests_cover_the_arch():
    other = with_arch(BASE, "cuda")
    assert other.digest() != BASE.digest() and other.drag_digest() != BASE.drag_digest()
    assert with_arch(BASE, "cpu").digest() == BASE.digest()


@pytest.mark.parametrize("override", ["particles.diameter=0.005", "particles.restitution=0.6",
                                      "gait.amplitude=0.9", "gait.cycles=3", "run.output_every=10", "run.dt=1e-5",
                                      "robot.vertical=true", "bed.seed=1",
                                      "contact.particle_body.tangential='mindlin'"])
def test_the_run_digest_covers_what_changes_the_trajectory_or_record(override):
    if override.startswith("contact.") and "contact" not in BASE.resolved():
        pytest.skip("no [contact] table yet")
    assert cfg(override).digest() != BASE.digest()


@pytest.mark.parametrize("override", ["gait.name='figure8'", "gait.amplitude=0.5", "gait.frequency=1.0",
                                      "rft.law='viscous'", "rft.frame='average'", "run.threads=3",
                                      "run.output_every=7", "robot.total_mass=2.0", "robot.vertical=true"])
def test_the_drag_digest_ignores_gait_rft_and_what_a_kinematic_drag_does_not_use(override):
    assert cfg(override).drag_digest() == BASE.drag_digest()


@pytest.mark.parametrize("override", ["particles.friction=0.3", "robot.friction=0.2",
                                      "robot.link_width=0.03", "robot.burial_depth=0.04", "drag.travel=0.05",
                                      "drag.steady_start=0.5", "bed.depth=0.14", "run.resettle_time=0.1"])
def test_the_drag_digest_covers_what_changes_the_drag(override):
    assert cfg(override).drag_digest() != BASE.drag_digest()


def test_both_digests_follow_the_engine_version(monkeypatch):
    run, drag = BASE.digest(), BASE.drag_digest()
    monkeypatch.setattr(dem.version, "ENGINE_VERSION", dem.version.ENGINE_VERSION + "-next")
    assert BASE.digest() != run and BASE.drag_digest() != drag
    monkeypatch.undo()
    assert BASE.digest() == run


def test_run_folders_are_named_by_the_run_digest(tmp_path):
    from validation.campaign.runner import run_dir
    assert run_dir(tmp_path, cfg("rft.frame='average'")) == run_dir(tmp_path, BASE) == tmp_path / "runs" / BASE.digest()


def test_the_campaign_contrast_laws_change_no_run_digest(tmp_path):
    from validation.config import load_campaign

    def digests(contrast):
        return [r.digest for r in load_campaign(overrides=parse_overrides(
            ['campaign.name="d"', f"campaign.prediction.contrast={contrast}",
             'campaign.sweeps={"gait.amplitude"=[0.5, 1.0]}'])).runs()]

    base = digests('["plastic-6mm", "viscous"]')
    assert len(set(base)) == 2
    assert digests("[]") == base and digests('["glass-3mm"]') == base
