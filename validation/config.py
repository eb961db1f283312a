"""Run configuration: the TOML schema of ``sandswim swim`` and ``sandswim drag`` (pydantic), defaults, errors.

A config file is TOML with the tables below; every key has a default (the paper's robot and medium, SI units),
unknown keys are refused, and all problems are reported at once, each with its key path, before anything is
built. Command-line overrides use the same key paths (``--set gait.amplitude=1.2``). The campaign runner extends
this schema; it is defined once, here.

[bed]        length, width [m] (footprint, x along the robot), depth [m] (settled bed height), seed, polydispersity
[particles]  diameter [m], density [kg/m^3], youngs_modulus [Pa], poisson_ratio, restitution, friction
             (particle-particle), wall_friction
[robot]      link_length, link_width, link_height [m], total_mass [kg], friction (particle-body), burial_depth
             [m] (top of the robot below the free surface), vertical (let the height move)
[gait]       name (circle, figure8, butterfly), amplitude [rad], direction (cw, ccw), frequency [Hz], cycles,
             ramp_cycles (length of the smooth start from the straight shape, in gait periods)
[run]        dt [s] (0: from the Hertz contact time), threads, arch, output_every, checkpoint_every [steps],
             resettle_time [s] (settling after burial)
[rft]        law (preset or law file), frame (middle, average, optimal)
[drag]       speeds [m/s], angles_deg, travel [m] (distance dragged per angle), lengths_in_links (link lengths to
             drag, to separate per-length and end-face forces), steady_start (fraction of the travel after which
             the forces count as steady and are averaged, default 1/3), error_blocks (the steady window is cut
             into this many equal blocks; standard error = std of the block means / sqrt(blocks), default 8)
"""

from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator


class ConfigError(ValueError):
    """One or more problems in a configuration, each named by its key path."""

    def __init__(self, problems: list[str], source: str = "config"):
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(problems))


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BedConfig(_Section):
    length: float = Field(0.60, gt=0, description="footprint along x [m]")
    width: float = Field(0.40, gt=0, description="footprint along y [m]")
    depth: float = Field(0.15, gt=0, description="settled bed height [m]")
    seed: int = Field(0, ge=0)
    polydispersity: float = Field(0.02, ge=0, lt=0.5)


class ParticlesConfig(_Section):
    diameter: float = Field(0.006, gt=0)
    density: float = Field(1060.0, gt=0)
    youngs_modulus: float = Field(5e7, gt=0)
    poisson_ratio: float = Field(0.3, gt=-1, lt=0.5)
    restitution: float = Field(0.5, gt=0, le=1)
    friction: float = Field(0.1, ge=0)
    wall_friction: float = Field(0.1, ge=0)


class RobotConfig(_Section):
    link_length: float = Field(0.147, gt=0)
    link_width: float = Field(0.028, gt=0)
    link_height: float = Field(0.054, gt=0)
    total_mass: float = Field(0.56, gt=0)
    friction: float = Field(0.4, ge=0)
    burial_depth: float = Field(0.055, ge=0)
    vertical: bool = False


class GaitConfig(_Section):
    name: Literal["circle", "figure8", "butterfly"] = "circle"
    amplitude: float = Field(1.0, gt=0, lt=np.pi)
    direction: Literal["cw", "ccw"] = "cw"
    frequency: float = Field(0.5, gt=0)
    cycles: int = Field(2, ge=1)
    ramp_cycles: float = Field(0.25, ge=0)


class RunConfig(_Section):
    dt: float = Field(0.0, ge=0, description="0: derived from the Hertz contact time")
    threads: int = Field(2, ge=1)
    arch: Literal["cpu", "cuda", "vulkan", "metal"] = "cpu"
    output_every: int = Field(100, ge=1)
    checkpoint_every: int = Field(20000, ge=1)
    resettle_time: float = Field(0.2, ge=0)


class RFTConfig(_Section):
    law: str = "plastic-6mm"
    frame: Literal["middle", "average", "optimal"] = "middle"


class DragConfig(_Section):
    speeds: tuple[float, ...] = (0.04,)
    angles_deg: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0)
    travel: float = Field(0.03, gt=0)
    lengths_in_links: tuple[float, ...] = (1.0,)
    steady_start: float = Field(1.0 / 3.0, ge=0, lt=1, description="fraction of travel before averaging")
    error_blocks: int = Field(8, ge=2, description="blocks of the steady window for standard errors")

    @model_validator(mode="after")
    def _ranges(self):
        problems = []
        if not self.speeds or any(not (s > 0 and np.isfinite(s)) for s in self.speeds):
            problems.append("speeds: every speed must be a positive number of m/s")
        if not self.angles_deg or any(not (0 <= a <= 90) for a in self.angles_deg):
            problems.append("angles_deg: every angle must lie in [0, 90] degrees")
        if not self.lengths_in_links or any(not (x > 0) for x in self.lengths_in_links):
            problems.append("lengths_in_links: every length must be > 0")
        if problems:
            raise ValueError("; ".join(problems))
        return self


class SwimConfig(_Section):
    bed: BedConfig = BedConfig()
    particles: ParticlesConfig = ParticlesConfig()
    robot: RobotConfig = RobotConfig()
    gait: GaitConfig = GaitConfig()
    run: RunConfig = RunConfig()
    rft: RFTConfig = RFTConfig()
    drag: DragConfig = DragConfig()

    @model_validator(mode="after")
    def _consistent(self):
        problems = check_consistency(self)
        if problems:
            raise ValueError("; ".join(problems))
        return self

    # ------------------------------------------------------------------ derived objects
    def geometry(self):
        from swimmer.geometry import Geometry
        r = self.robot
        return Geometry(link_length=r.link_length, link_width=r.link_width, link_height=r.link_height,
                        total_mass=r.total_mass)

    def gait_object(self):
        from swimmer.gaits import make_gait
        return make_gait(self.gait.name, self.gait.amplitude, self.gait.direction)

    def resolved(self) -> dict:
        """The full config as plain data (every default filled in)."""
        return json.loads(self.model_dump_json())

    def digest(self) -> str:
        """A short hash of the resolved config (names run directories)."""
        text = json.dumps(self.resolved(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def check_consistency(cfg: SwimConfig) -> list[str]:
    """Cross-field checks: the robot inside the bed, resolvable by the particles, a valid gait."""
    from swimmer.geometry import Geometry, outer_links_clearance

    problems = []
    r, b, p = cfg.robot, cfg.bed, cfg.particles
    floor_gap = b.depth - r.burial_depth - r.link_height
    if floor_gap < 2 * p.diameter:
        problems.append(f"robot.burial_depth: the robot's bottom would be {floor_gap:.4g} m above the floor; "
                        f"allowed: burial_depth + link_height <= bed.depth - 2 particle diameters "
                        f"(<= {b.depth - 2 * p.diameter - r.link_height:.4g} m here)")
    if 3 * r.link_length >= b.length:
        problems.append(f"bed.length: {b.length} m must exceed the straight robot's length "
                        f"{3 * r.link_length:.4g} m")
    if r.link_width >= b.width:
        problems.append(f"bed.width: {b.width} m must exceed robot.link_width {r.link_width} m")
    if r.link_width < 4 * p.diameter - 1e-12:
        problems.append(f"particles.diameter: {p.diameter} m is too coarse for links {r.link_width} m wide; "
                        f"allowed: diameter <= link_width / 4 = {r.link_width / 4:.4g} m")
    try:
        gait = cfg.gait_object()
        geo = Geometry(link_length=r.link_length, link_width=r.link_width, link_height=r.link_height,
                       total_mass=r.total_mass)
        alpha = gait.shape(np.linspace(0, 2 * np.pi, 721))
        clearance = outer_links_clearance(alpha, geo)
        if clearance.min() <= 0:
            worst = alpha[int(np.argmin(clearance))]
            problems.append(f"gait.amplitude: the {cfg.gait.name} gait makes the back and front links touch "
                            f"(at alpha = ({worst[0]:.3f}, {worst[1]:.3f}) rad); lower the amplitude")
    except ValueError as err:
        problems.append(f"gait: {err}")
    return problems


def _format_errors(err: ValidationError) -> list[str]:
    out = []
    for e in err.errors():
        path = ".".join(str(x) for x in e["loc"])
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "extra_forbidden":
            msg = "unknown key"
        got = e.get("input")
        suffix = f" (got {got!r})" if e["type"] != "extra_forbidden" and not isinstance(got, dict) else ""
        out.append(f"{path}: {msg}{suffix}" if path else f"{msg}")
    return out


def parse_overrides(pairs: list[str] | None) -> dict:
    """``key.path=value`` strings (values parsed as TOML) into a nested dict."""
    nested: dict = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise ConfigError([f"--set {pair!r}: expected KEY.PATH=VALUE"])
        key, value = pair.split("=", 1)
        try:
            parsed = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            parsed = value  # a bare word: a string
        node = nested
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = parsed
    return nested


def merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for k, v in extra.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def load_config(path: str | Path | None = None, overrides: dict | None = None, schema=SwimConfig):
    """Read, merge overrides into, and validate a config; raises ConfigError listing every problem."""
    data: dict[str, Any] = {}
    source = "config"
    if path is not None:
        source = str(path)
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError([f"no such config file {path}"], source) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ConfigError([f"not valid TOML: {err}"], source) from None
    data = merge(data, overrides or {})
    try:
        return schema.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_format_errors(err), source) from None
