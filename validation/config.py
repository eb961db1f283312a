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
[contact]    sub-tables particle_particle, particle_wall, particle_body (the engine's contact laws, ``dem.model``):
             normal ("hertz_tsuji" default, or "goldman" with goldman_k [N/m^1.5] and goldman_gn [N s/m^1.5]),
             tangential ("coulomb_nohistory" default, "mindlin", "mindlin_rescale": Mindlin with the history
             rescaled on unloading, as LAMMPS), x_gamma_t (tangential damping / normal damping), tsuji_alpha
             ("exact" default: the configured particles.restitution is the simulated one; "polynomial": the
             Tsuji/LAMMPS polynomial, which gives e = 0.65 for a configured 0.5: only for LAMMPS parity). The
             friction coefficients stay in [particles] (friction, wall_friction) and [robot] (friction).
[run]        dt [s] (0: from the Hertz contact time), threads, arch (cpu, cuda, vulkan; not metal: no f64),
             output_every, checkpoint_every [steps], resettle_time [s] (settling after burial), snapshot_frames
             (frames of the bed-slice snapshots a swim writes to snapshots.h5 for its animation; 0: none),
             keep_awake (true: one idle-priority busy loop per core while the run lasts; faster on a VM),
             contact_sums ("gather" default, or "fixed_point": each pair once, summed as 64-bit integers; as
             deterministic, faster on large beds and slower on small ones, not bitwise the gather's)
[rft]        law (preset or law file), frame (middle, average, optimal)
[campaign]   (``sandswim campaign`` only; ``sandswim swim`` validates and ignores it) name, law, sweeps, groups,
             workers, [campaign.prediction], [campaign.outputs], [campaign.convergence]: see
             ``CampaignSection`` below
[drag]       speeds [m/s], angles_deg, travel [m] (distance dragged per angle), lengths_in_links (link lengths to
             drag, to separate per-length and end-face forces), steady_start (fraction of the travel after which
             the forces count as steady and are averaged, default 1/3), error_blocks (the steady window is cut
             into this many equal blocks; standard error = std of the block means / sqrt(blocks), default 8),
             return_pass (true: after each first pass drag the link straight back through its own wake and
             report that pass's steady force beside the first's; default false)
"""

from __future__ import annotations

import hashlib
import itertools
import json
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from swimmer.gaits import DIRECTIONS, GAIT_NAMES  # the one registry of gait names


class ConfigError(ValueError):
    """One or more problems in a configuration, each named by its key path."""

    def __init__(self, problems: list[str], source: str = "config"):
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(problems))


class _Section(BaseModel):
    # allow_inf_nan=False: inf and nan in any number (lengths, frequencies, times, ramps, dt, moduli, sweeps,
    # lists) give the same "finite number" error naming the key
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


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
    settling_restitution: float | None = Field(
        None, gt=0, le=1, description="the restitution the bed settles with (None: restitution); the burial's "
        "resettling and the swim or drag use restitution. Separates a restitution's effect on the bed's packing "
        "from its effect on dissipation during the motion (issue 11's restitution factor)")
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
    start_x: float = Field(0.0, description="m: where the middle link starts along the bed's length, from the "
                           "footprint's centre (negative: back from it, so that a forward swim has room ahead)")


class GaitConfig(_Section):
    name: Literal[GAIT_NAMES] = "circle"
    amplitude: float = Field(1.0, gt=0, lt=np.pi)
    direction: Literal[DIRECTIONS] = "cw"
    frequency: float = Field(0.5, gt=0)
    cycles: int = Field(2, ge=1)
    ramp_cycles: float = Field(0.25, ge=0)


try:  # the engine's law names (one registry, dem.model)
    from dem.model import NORMAL_LAWS, TANGENTIAL_LAWS
except ImportError:  # pragma: no cover
    NORMAL_LAWS, TANGENTIAL_LAWS = ("hertz_tsuji", "goldman"), ("coulomb_nohistory", "mindlin")
TSUJI_ALPHAS = ("exact", "polynomial")


class ContactKindConfig(_Section):
    """One contact kind's laws (``dem.model.ContactLaw`` without its friction, which [particles]/[robot] hold)."""

    normal: Literal[NORMAL_LAWS] = "hertz_tsuji"
    goldman_k: float | None = Field(None, gt=0, description="Goldman stiffness k [N/m^1.5]")
    goldman_gn: float | None = Field(None, ge=0, description="Goldman damping G_n [N s/m^1.5]")
    tangential: Literal[TANGENTIAL_LAWS] = "coulomb_nohistory"
    x_gamma_t: float = Field(1.0, ge=0, description="tangential damping gamma_t / normal damping eta_n")
    tsuji_alpha: Literal[TSUJI_ALPHAS] = "exact"

    @model_validator(mode="after")
    def _goldman(self):
        if self.normal == "goldman":
            missing = [k for k in ("goldman_k", "goldman_gn") if getattr(self, k) is None]
            if missing:
                raise ValueError(f"normal = 'goldman' needs {' and '.join(missing)}")
        else:
            given = [k for k in ("goldman_k", "goldman_gn") if getattr(self, k) is not None]
            if given:
                raise ValueError(f"{' and '.join(given)} only apply to normal = 'goldman' (normal is "
                                 f"{self.normal!r})")
        return self


class ContactConfig(_Section):
    particle_particle: ContactKindConfig = ContactKindConfig()
    particle_wall: ContactKindConfig = ContactKindConfig()
    particle_body: ContactKindConfig = ContactKindConfig()


class RunConfig(_Section):
    dt: float = Field(0.0, ge=0, description="0: derived from the Hertz contact time")
    threads: int = Field(2, ge=1, le=1024)
    arch: Literal["cpu", "cuda", "vulkan", "metal"] = "cpu"
    output_every: int = Field(100, ge=1)
    checkpoint_every: int = Field(20000, ge=1)
    resettle_time: float = Field(0.2, ge=0)
    snapshot_frames: int = Field(300, ge=0, le=5000, description="frames of the slice snapshots (snapshots.h5) "
                                 "over a swim; 0: none. An observer only: not in the run digest")
    keep_awake: bool = Field(False, strict=True, description="one idle-priority busy loop per core while the run "
                             "lasts (dem.runtime.keep_cores_awake): faster on VMs whose idle vCPUs halt; the "
                             "same bits; not in any digest")
    contact_sums: Literal["gather", "fixed_point"] = Field(
        "gather", description="how each particle's contact forces are summed (dem.step): 'gather' (each pair's "
        "result added in the particle's list order, f64) or 'fixed_point' (each pair evaluated once, its force "
        "and torque added as 64-bit fixed-point integers: order-free, so as deterministic; faster on large beds, "
        "slower on small ones; each contact rounded to 2^-36 of the lightest sphere's weight). In the run and "
        "drag digests only when 'fixed_point'; beds are settled with 'gather' either way")

    @model_validator(mode="after")
    def _arch(self):
        if self.arch == "metal":
            raise ValueError("arch: 'metal' has no f64 and the engine is f64 throughout; use 'cpu', 'cuda' or "
                             "'vulkan' (on a device with f64)")
        return self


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
    return_pass: bool = Field(False, strict=True, description="drag back along -U through the wake after each pass")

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


class SweepRange(_Section):
    """``{start, stop, num}``: num evenly spaced values from start to stop inclusive (numpy.linspace)."""

    start: float
    stop: float
    num: int = Field(ge=1, le=1000)

    def values(self) -> list[float]:
        return [float(v) for v in np.linspace(self.start, self.stop, self.num)]


class CampaignGroup(_Section):
    """One family of runs: ``set`` fixes key paths for the group, ``sweeps`` adds (or replaces) sweeps."""

    name: str = Field("", pattern=r"^[A-Za-z0-9_.-]*$")
    set: dict[str, Any] = {}
    sweeps: dict[str, Any] = {}


class PredictionConfig(_Section):
    """How rft_model predicts each run's gait: connection grid (min, max, n) [rad], directions, steps per cycle,
    the number of amplitudes on the RFT curves of the sweep figures, and ``contrast``: more laws (presets or law
    files, relative to the config file's folder) every run is also predicted with, beside the comparison law
    (``validation.analysis.compare``: comparison/contrast.csv); ``evidence_drags``: drag_summary.json files of
    drags run outside the campaign (relative to the config file's folder; e.g. configs/drag_wake.toml's), whose
    rate, end-face and wake measures the report's Evidence section states beside the campaign's own calibration
    drags (``validation.analysis.evidence``). Analysis only: in no run's digest."""

    grid: tuple[float, float, int] = (-2.5, 2.5, 41)
    directions: int = Field(24, ge=3)
    steps: int = Field(400, ge=8)
    curve_points: int = Field(25, ge=2)
    contrast: tuple[str, ...] = ("plastic-6mm", "viscous")
    evidence_drags: tuple[str, ...] = ()

    @model_validator(mode="after")
    def _grid(self):
        lo, hi, n = self.grid
        if not (-np.pi <= lo < hi <= np.pi) or n < 3:
            raise ValueError(f"grid: (min, max, n) with -pi <= min < max <= pi and n >= 3, got {self.grid}")
        return self


class OutputsConfig(_Section):
    figures: bool = True
    report: Literal["markdown", "html", "none"] = "markdown"
    figure_format: Literal["png", "svg", "pdf"] = "png"


class ConvergenceConfig(_Section):
    """[campaign.convergence]: how ``validation.analysis.convergence`` reads a convergence study (groups named
    ``<study>.base``, ``<study>.seeds``, ``<study>.<factor>[.<level>]``). Analysis only: no run's digest."""

    skip_cycles: int = Field(0, ge=0, description="start-up cycles left out of every run's per-cycle mean")
    tolerance: float = Field(0.05, gt=0, lt=1, description="relative effect below which a factor is converged")
    wall_clearance: float = Field(5.0, ge=0, description="particle diameters: a cycle in which a link corner "
                                  "comes closer than this to a side wall (summary.json wall_clearance) is left "
                                  "out of the convergence study and the comparison, with every later cycle")


def manifest_convergence(manifest: dict) -> ConvergenceConfig:
    """The [campaign.convergence] table of a campaign manifest (campaign.json), with the defaults of the keys a
    manifest written before they existed lacks."""
    return ConvergenceConfig.model_validate(manifest["config"]["campaign"].get("convergence") or {})


class CampaignSection(_Section):
    """The [campaign] table.

    name: names the default output folder (out/campaign/<name>).
    law: the RFT law the DEM runs are compared with: "rft" (each run's [rft].law), a preset (viscous,
        glass-3mm, plastic-6mm), a law file (JSON; relative paths from the config file's folder), or
        "calibrate" (run ``validation.runs.drag.run_drag`` on the base config first and use its drag_law_v2.json,
        the side law plus the end faces; else its drag_law.json, else drag_law_tabulated.json).
    sweeps: key path -> list of values, or {start, stop, num}; the runs are their cartesian product. Key paths
        name config keys, e.g. ``"gait.amplitude" = [0.5, 1.0]`` (TOML dotted keys work too).
    groups: [[campaign.groups]] tables (name, set, sweeps): each group is its own cartesian product of the
        campaign's and its own sweeps, with ``set`` applied; without groups, one group of the campaign's sweeps.
    workers: runs at once (the command line's --workers wins).
    convergence: [campaign.convergence] (``ConvergenceConfig``): skip_cycles, tolerance of a convergence study,
        wall_clearance (the least wall distance of a cycle that the convergence study and the comparison use).
    """

    name: str = Field("campaign", pattern=r"^[A-Za-z0-9_.-]+$")
    law: str = "rft"
    sweeps: dict[str, Any] = {}
    groups: tuple[CampaignGroup, ...] = ()
    workers: int = Field(1, ge=1)
    prediction: PredictionConfig = PredictionConfig()
    outputs: OutputsConfig = OutputsConfig()
    convergence: ConvergenceConfig = ConvergenceConfig()


class SwimConfig(_Section):
    bed: BedConfig = BedConfig()
    particles: ParticlesConfig = ParticlesConfig()
    robot: RobotConfig = RobotConfig()
    gait: GaitConfig = GaitConfig()
    contact: ContactConfig = ContactConfig()
    run: RunConfig = RunConfig()
    rft: RFTConfig = RFTConfig()
    drag: DragConfig = DragConfig()
    campaign: CampaignSection | None = None  # read by the campaign runner only; not part of a run's digest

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
        """The full config of one run as plain data (every default filled in; without the [campaign] table)."""
        return json.loads(self.model_dump_json(exclude={"campaign"}))

    def digest(self) -> str:
        """The run digest: a short hash of what changes a swim's DEM trajectory or its record, and the engine
        version (names run folders; checkpoints and summaries carry it). Left out (``NOT_IN_RUN_DIGEST``): [rft]
        (the comparison's law and frame: computed by ``validation.analysis.compare``, not by the run), [drag],
        run.threads (results are bitwise the same for any thread count), run.checkpoint_every (a resumed run
        equals an unbroken one), run.snapshot_frames (an observer that only reads) and run.keep_awake (scheduling
        only). run.output_every is in: it changes the stored record. robot.start_x is in only when not 0 and
        run.contact_sums only when not "gather": at those defaults the digest is that of a config before the key
        existed."""
        resolved = _without_new_defaults(self.resolved())
        if self.robot.start_x == 0:
            del resolved["robot"]["start_x"]
        return _digest(resolved, NOT_IN_RUN_DIGEST)

    def drag_digest(self) -> str:
        """The drag calibration's digest (names its folder and its parts): what changes ``run_drag``'s result,
        i.e. the bed, particles, contact laws, robot link geometry, burial and friction, the [drag] table,
        run.dt, run.resettle_time, run.arch and the engine version; not [gait], [rft], the robot's mass,
        vertical freedom (the dragged link is kinematic) or start (the drag places its own link), run.threads / output_every / checkpoint_every.
        drag.return_pass is in only when true and run.contact_sums only when not "gather": at those defaults the
        digest is that of a config before the keys existed."""
        resolved = _without_new_defaults(self.resolved())
        if not self.drag.return_pass:
            del resolved["drag"]["return_pass"]
        return _digest(resolved, NOT_IN_DRAG_DIGEST)


#: config keys a run digest leaves out: section -> None (the whole table) or the keys of the section
NOT_IN_RUN_DIGEST = {"rft": None, "drag": None,
                     "run": ("threads", "checkpoint_every", "snapshot_frames", "keep_awake")}
#: config keys the drag digest leaves out
NOT_IN_DRAG_DIGEST = {"gait": None, "rft": None, "robot": ("total_mass", "vertical", "start_x"),
                      "run": ("threads", "output_every", "checkpoint_every", "snapshot_frames", "keep_awake")}


def _without_new_defaults(resolved: dict) -> dict:
    """``resolved`` without the keys added after runs were committed, where they hold the behaviour of before
    (run.contact_sums = "gather", particles.settling_restitution = None), so that those runs' digests stay
    valid."""
    if resolved["run"].get("contact_sums") == "gather":
        del resolved["run"]["contact_sums"]
    if resolved["particles"].get("settling_restitution", 0) is None:
        del resolved["particles"]["settling_restitution"]
    return resolved


def _digest(resolved: dict, leave_out: dict) -> str:
    """16 hex digits of sha256 over the resolved config without ``leave_out``, plus ``dem.version.ENGINE_VERSION``."""
    from dem.version import ENGINE_VERSION

    kept = {}
    for section, value in resolved.items():
        if section in leave_out and leave_out[section] is None:
            continue
        drop = leave_out.get(section) or ()
        kept[section] = {k: v for k, v in value.items() if k not in drop} if isinstance(value, dict) else value
    text = json.dumps({"config": kept, "engine_version": ENGINE_VERSION}, sort_keys=True, separators=(",", ":"))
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
    elif abs(r.start_x) + 1.5 * r.link_length >= 0.5 * b.length:
        room = 0.5 * b.length - 1.5 * r.link_length
        problems.append(f"robot.start_x: {r.start_x} m puts the straight robot through an end wall; allowed: "
                        f"|start_x| < bed.length / 2 - 1.5 link_length = {room:.4g} m here")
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
        if not key.strip() or any(not part.strip() for part in key.strip().split(".")):
            raise ConfigError([f"--set {pair!r}: expected KEY.PATH=VALUE with a key path like gait.amplitude"])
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


def read_config_data(path: str | Path | None = None, overrides: dict | None = None) -> tuple[dict, str]:
    """The TOML data of a config file (or {}) with overrides merged in, and the name to report errors under."""
    data: dict[str, Any] = {}
    source = "config"
    if path is not None:
        source = str(path)
        try:
            data = tomllib.loads(Path(path).read_text())
        except FileNotFoundError:
            raise ConfigError([f"no such config file {path}"], source) from None
        except IsADirectoryError:
            raise ConfigError([f"{path} is a directory, not a config file"], source) from None
        except OSError as err:
            raise ConfigError([f"unreadable config file ({err.strerror or err})"], source) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise ConfigError([f"not valid TOML: {err}"], source) from None
    return merge(data, overrides or {}), source


def _config_relative(value: str, source_dir: Path | None) -> Path:
    """A path a config names: relative ones from the config file's folder where that exists, else as given."""
    path = Path(value).expanduser()
    if not path.is_absolute() and source_dir is not None and (source_dir / path).exists():
        path = source_dir / path
    return path


def resolve_law(value, source_dir: Path | None, key: str, extra_names: tuple = ()) -> tuple[Any, str | None]:
    """(the law as a config stores it, a problem or None): a preset name (or one of ``extra_names``) as it is, a
    law file (relative paths from the config file's folder, else the working directory) as its absolute path,
    once it has been loaded (a law file that does not load is a problem now, not at the end of a run)."""
    from rft_model.laws import PRESET_NAMES, LawError, load_law

    if not isinstance(value, str):
        return value, None  # the schema reports the type
    if value in PRESET_NAMES or value in extra_names:
        return value, None
    path = _config_relative(value, source_dir)
    if not path.is_file():
        names = ", ".join((*extra_names, *PRESET_NAMES))
        where = f" (looked beside the config in {source_dir} and in the working directory)" if source_dir else ""
        return value, f"{key}: {value!r} is neither a preset ({names}) nor an existing law file{where}"
    try:
        load_law(str(path))
    except LawError as err:
        return value, f"{key}: {err}"
    return str(path.resolve()), None


def _resolve_run_law(data: dict, source_dir: Path | None, problems: list[str], key: str = "rft.law") -> dict:
    rft = data.get("rft")
    if isinstance(rft, dict) and "law" in rft:
        law, why = resolve_law(rft["law"], source_dir, key)
        if why:
            problems.append(why)
        data = {**data, "rft": {**rft, "law": law}}
    return data


def load_config(path: str | Path | None = None, overrides: dict | None = None, schema=SwimConfig):
    """Read, merge overrides into, and validate a config; raises ConfigError listing every problem.

    [rft].law is checked here like every other key: a preset, or a law file (relative to the config file's folder)
    that loads; the config then holds the file's absolute path."""
    data, source = read_config_data(path, overrides)
    source_dir = Path(path).resolve().parent if path is not None else None
    problems: list[str] = []
    data = _resolve_run_law(data, source_dir, problems)
    try:
        cfg = schema.model_validate(data)
    except ValidationError as err:
        problems = _format_errors(err) + problems
    if problems:
        raise ConfigError(problems, source)
    return cfg


# ---------------------------------------------------------------------------------------------------- campaigns
CAMPAIGN_LAWS = ("rft", "calibrate")  # besides presets and law files


@dataclass(frozen=True)
class CampaignRun:
    """One expanded run: its group, the swept values (key path -> value) and its validated config."""

    index: int
    group: str
    values: dict
    config: SwimConfig

    @property
    def digest(self) -> str:
        return self.config.digest()

    def label(self) -> str:
        parts = [self.group] if self.group else []
        parts += [f"{k}={v}" for k, v in self.values.items()]
        return " ".join(parts) or "base"


def _is_range(value) -> bool:
    return isinstance(value, dict) and "start" in value


def flatten_key_paths(table: dict, prefix: str = "", stop=_is_range) -> dict[str, Any]:
    """Nested tables to ``a.b`` key paths (TOML dotted keys and quoted "a.b" keys alike); ``stop`` leaves
    matching dicts (sweep ranges) as values."""
    out = {}
    for key, value in table.items():
        path = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, dict) and not stop(value):
            out.update(flatten_key_paths(value, path, stop))
        else:
            out[path] = value
    return out


def _nest(flat: dict) -> dict:
    nested: dict = {}
    for path, value in flat.items():
        node = nested
        *parents, leaf = path.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return nested


def check_key_path(path: str) -> str | None:
    """None when ``path`` names a run-config key (section.key, or section.table.key for [contact]), else what is
    wrong with it."""
    sections = {k: f.annotation for k, f in SwimConfig.model_fields.items() if k != "campaign"}
    parts = path.split(".")
    if len(parts) < 2 or parts[0] not in sections:
        return f"not a config key path (section.key with section one of {', '.join(sections)})"
    model, where = sections[parts[0]], f"[{parts[0]}]"
    for i, part in enumerate(parts[1:], start=1):
        keys = model.model_fields
        if part not in keys:
            return f"unknown key {part!r} of {where} (known: {', '.join(keys)})"
        sub = keys[part].annotation
        is_table = isinstance(sub, type) and issubclass(sub, BaseModel)
        last = i == len(parts) - 1
        if is_table and last:
            return f"{where}.{part} is a table; name one of its keys ({', '.join(sub.model_fields)})"
        if not is_table and not last:
            return f"{'.'.join(parts[:i + 1])} is a value, not a table"
        if is_table:
            model, where = sub, f"{where[:-1]}.{part}]"
    return None


def _sweep_values(where: str, spec, problems: list[str]) -> list:
    if _is_range(spec):
        try:
            return SweepRange.model_validate(spec).values()
        except ValidationError as err:
            problems += [f"{where}.{p}" for p in _format_errors(err)]
            return []
    if isinstance(spec, list):
        if not spec:
            problems.append(f"{where}: an empty list of values")
        return list(spec)
    problems.append(f"{where}: expected a list of values or {{start, stop, num}} (got {spec!r})")
    return []


def expand_campaign(base: dict, section: CampaignSection) -> tuple[list[tuple[str, dict, dict]], list[str]]:
    """The runs of a campaign as (group, swept values, raw run data) and the problems of its sweeps."""
    problems: list[str] = []
    groups = section.groups or (CampaignGroup(),)
    top = flatten_key_paths(section.sweeps)
    out = []
    for gi, group in enumerate(groups):
        gwhere = f"campaign.groups.{gi}" if section.groups else "campaign"
        fixed = flatten_key_paths(group.set, stop=lambda v: False)
        own = flatten_key_paths(group.sweeps)
        for path in fixed:
            if (why := check_key_path(path)) is not None:
                problems.append(f"{gwhere}.set.{path}: {why}")
        sweeps: dict[str, list] = {}
        for where, table in (("campaign.sweeps", top), (f"{gwhere}.sweeps", own)):
            for path, spec in table.items():
                if (why := check_key_path(path)) is not None:
                    problems.append(f"{where}.{path}: {why}")
                    continue
                sweeps[path] = _sweep_values(f"{where}.{path}", spec, problems)
        keys = list(sweeps)
        for combo in itertools.product(*(sweeps[k] for k in keys)):
            values = dict(zip(keys, combo))
            out.append((group.name, values, merge(merge(base, _nest(fixed)), _nest(values))))
    return out, problems


def _check_campaign_law(law: str, source_dir: Path | None) -> tuple[str, str | None]:
    """(the law as the campaign stores it, a problem or None)."""
    return resolve_law(law, source_dir, "campaign.law", extra_names=CAMPAIGN_LAWS)


def _check_contrast_laws(laws, source_dir: Path | None) -> tuple[tuple[str, ...], list[str]]:
    """[campaign.prediction].contrast resolved like [rft].law (presets as they are, law files as absolute paths)
    and its problems: each entry a preset or an existing law file, none twice."""
    out, problems = [], []
    for i, value in enumerate(laws):
        law, why = resolve_law(value, source_dir, f"campaign.prediction.contrast.{i}")
        if why:
            problems.append(why + " (contrast laws: presets or law files; 'rft' and 'calibrate' are "
                                  "campaign.law choices only)")
        elif law in out:
            problems.append(f"campaign.prediction.contrast.{i}: {value!r} is listed twice")
        out.append(law)
    return tuple(out), problems


def _check_evidence_drags(files, source_dir: Path | None) -> tuple[tuple[str, ...], list[str]]:
    """[campaign.prediction].evidence_drags as absolute paths (relative ones from the config file's folder, else
    the working directory) and their problems: each an existing drag_summary.json that reads as a JSON object."""
    out, problems = [], []
    for i, value in enumerate(files):
        path = _config_relative(value, source_dir)
        key = f"campaign.prediction.evidence_drags.{i}"
        if path.name != "drag_summary.json" or not path.is_file():
            problems.append(f"{key}: {value!r} is not an existing drag_summary.json (a `sandswim drag` output; "
                            f"relative paths from the config's folder {source_dir})")
        else:
            try:
                ok = isinstance(json.loads(path.read_text()), dict)
            except (OSError, ValueError):
                ok = False
            if not ok:
                problems.append(f"{key}: {value!r} does not read as a drag summary (a JSON object)")
        out.append(str(path.resolve()) if path.is_file() else value)
    return tuple(out), problems


def _resolve_swept_laws(campaign: dict, source_dir: Path | None, problems: list[str]) -> dict:
    """rft.law values in [campaign] sweeps and groups' set/sweeps resolved like [rft].law (key path -> values)."""
    def fix_table(table, where, stop):
        if not isinstance(table, dict):
            return table
        flat = flatten_key_paths(table, stop=stop)
        if "rft.law" not in flat:
            return table
        spec = flat["rft.law"]
        if isinstance(spec, list):
            values = []
            for i, v in enumerate(spec):
                law, why = resolve_law(v, source_dir, f"{where}.rft.law.{i}")
                values.append(law)
                if why:
                    problems.append(why)
            flat["rft.law"] = values
        elif isinstance(spec, str):
            flat["rft.law"], why = resolve_law(spec, source_dir, f"{where}.rft.law")
            if why:
                problems.append(why)
        return flat

    out = dict(campaign)
    if "sweeps" in out:
        out["sweeps"] = fix_table(out["sweeps"], "campaign.sweeps", _is_range)
    if isinstance(out.get("groups"), list):
        groups = []
        for gi, g in enumerate(out["groups"]):
            if isinstance(g, dict):
                g = dict(g)
                if "set" in g:
                    g["set"] = fix_table(g["set"], f"campaign.groups.{gi}.set", lambda v: False)
                if "sweeps" in g:
                    g["sweeps"] = fix_table(g["sweeps"], f"campaign.groups.{gi}.sweeps", _is_range)
            groups.append(g)
        out["groups"] = groups
    return out


class CampaignConfig(SwimConfig):
    """A run config plus its [campaign] table; ``runs()`` are the expanded, validated run configs."""

    campaign: CampaignSection = CampaignSection()

    def runs(self) -> list[CampaignRun]:
        expanded, problems = expand_campaign(self.resolved(), self.campaign)
        if problems:
            raise ConfigError(problems)
        out = []
        for i, (group, values, data) in enumerate(expanded):
            out.append(CampaignRun(index=i, group=group, values=values, config=SwimConfig.model_validate(data)))
        return out

    def campaign_resolved(self) -> dict:
        """The whole campaign as plain data: the base run config and the [campaign] table."""
        return {**self.resolved(), "campaign": json.loads(self.campaign.model_dump_json())}


def load_campaign(path: str | Path | None = None, overrides: dict | None = None) -> CampaignConfig:
    """Read and validate a campaign: its tables, its sweeps and every expanded run, all problems at once.

    Problems of the base tables are reported once; a problem only some runs have is reported per run, named by
    its group and swept values. Raises ConfigError before any run starts.
    """
    data, source = read_config_data(path, overrides)
    source_dir = Path(path).resolve().parent if path is not None else None
    problems: list[str] = []
    raw_campaign = data.get("campaign", {})
    if isinstance(raw_campaign, dict):
        raw_campaign = _resolve_swept_laws(raw_campaign, source_dir, problems)
    base = _resolve_run_law({k: v for k, v in data.items() if k != "campaign"}, source_dir, problems)
    section = None
    try:
        section = _CampaignOnly.model_validate({"campaign": raw_campaign}).campaign
    except ValidationError as err:
        problems += _format_errors(err)
        try:  # still check the sweeps and the law when only other keys of [campaign] are wrong
            section = CampaignSection.model_validate(
                {k: raw_campaign[k] for k in ("sweeps", "groups", "law") if k in raw_campaign})
        except (ValidationError, TypeError):
            section = None
    base_problems: list[str] = []
    try:
        SwimConfig.model_validate(base)
    except ValidationError as err:
        base_problems = _format_errors(err)
    problems += base_problems
    if section is not None:
        law, why = _check_campaign_law(section.law, source_dir)
        if why:
            problems.append(why)
        section = section.model_copy(update={"law": law})
        contrast, contrast_problems = _check_contrast_laws(section.prediction.contrast, source_dir)
        drags, drag_problems = _check_evidence_drags(section.prediction.evidence_drags, source_dir)
        problems += contrast_problems + drag_problems
        section = section.model_copy(update={"prediction": section.prediction.model_copy(
            update={"contrast": contrast, "evidence_drags": drags})})
        expanded, sweep_problems = expand_campaign(base, section)
        problems += sweep_problems
        for i, (group, values, run_data) in enumerate(expanded):  # (bad sweeps left out of the expansion)
            try:
                SwimConfig.model_validate(run_data)
            except ValidationError as err:
                label = " ".join(([group] if group else []) + [f"{k}={v!r}" for k, v in values.items()])
                for p in _format_errors(err):
                    if p not in base_problems:
                        problems.append(f"campaign run {i} ({label}): {p}")
    if problems:
        raise ConfigError(problems, source)
    return CampaignConfig.model_validate({**base, "campaign": section.model_dump()})


class _CampaignOnly(BaseModel):
    model_config = ConfigDict(extra="ignore")
    campaign: CampaignSection = CampaignSection()
