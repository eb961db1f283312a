"""validation.analysis.footprint: the region the links sweep (nonlinear RFT, travel scaled) and the bed around it."""

import pytest

from validation.analysis import footprint
from validation.config import load_config, parse_overrides


def cfg(*overrides):
    return load_config(None, parse_overrides(["rft.law='viscous'", "bed.length=1.2", "bed.width=0.8", *overrides]))


def test_without_travel_the_region_is_the_shapes_about_the_start():
    c = cfg()
    region = footprint.swept_region(c, cycles=1.0, travel_factor=0.0, steps=120)
    L, w = c.robot.link_length, c.robot.link_width
    # the straight robot reaches 1.5 L; an outer link turned by alpha about its joint at L / 2 reaches
    # L / 2 + L cos(alpha) + w / 2 |sin(alpha)| <= L / 2 + sqrt(L^2 + w^2 / 4)
    reach = 0.5 * L + (L ** 2 + 0.25 * w ** 2) ** 0.5
    for end in (-region["x"][0], region["x"][1]):
        assert 1.5 * L <= end <= reach + 1e-12
    assert region["y"][1] > 0.5 * c.robot.link_width and region["y"][0] < -0.5 * c.robot.link_width


def test_clockwise_is_the_mirror_of_counter_clockwise_and_travel_grows_the_region():
    # the reversed circle swims the other way (x -> -x; test_contrast's mirror image)
    cw = footprint.swept_region(cfg("gait.direction='cw'"), cycles=3.0, steps=120)
    ccw = footprint.swept_region(cfg("gait.direction='ccw'"), cycles=3.0, steps=120)
    assert cw["x"] == pytest.approx((-ccw["x"][1], -ccw["x"][0]), abs=1e-9)
    assert cw["y"] == pytest.approx(ccw["y"], abs=1e-9)
    far = footprint.swept_region(cfg("gait.direction='cw'"), cycles=3.0, travel_factor=2.0, steps=120)
    assert far["x"][1] > cw["x"][1] + 0.5 * 3 * abs(cw["rft_net_per_cycle"][0]) * 3 * 0.147


def test_the_bed_leaves_the_margin_on_the_nearest_side():
    c = cfg("gait.cycles=3")
    region = footprint.swept_region(c, steps=120)
    bed = footprint.bed_for(region, margin=0.05)
    sized = cfg("gait.cycles=3", f"bed.length={bed['length']}", f"bed.width={bed['width']}",
                f"robot.start_x={bed['start_x']}")
    assert footprint.clearance(sized, region) == pytest.approx(0.05, abs=1e-12)
    (x0, x1) = region["x"]
    assert 0.5 * sized.bed.length + bed["start_x"] + x0 == pytest.approx(0.05)  # both ends get the margin
    assert sized.bed.length - (0.5 * sized.bed.length + bed["start_x"] + x1) == pytest.approx(0.05)


def test_the_command_prints_every_run_of_a_campaign(capsys):
    from pathlib import Path
    study = Path(__file__).resolve().parents[1] / "configs" / "validation_study.toml"
    assert footprint.main([str(study), "--cycles", "1", "--travel-factor", "2.2"]) == 0
    out = capsys.readouterr().out
    assert "circle.base" in out and "figure8.base" in out and "travel factor 2.2" in out
