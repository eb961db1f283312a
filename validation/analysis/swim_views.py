"""What a person wants to see of one swim: an animation of a horizontal slice of the bed, and the body's path beside
nonlinear RFT's.

- ``slice_animation``: from a run's ``snapshots.h5`` (``validation.runs.swim.SliceSnapshots``: the particles of a
  slab at the robot's mid-height +- one diameter, and the link poses), a top view of that slice: particles as
  discs coloured by speed (one colour scale for the whole film), the three links drawn as rectangles, the body
  (middle-link) frame's path traced. A GIF (matplotlib's PillowWriter; Pillow comes with matplotlib), or an MP4
  when asked for and ffmpeg is installed. At most ``MAX_FRAMES`` frames and about ``MAX_BYTES``.
- ``path_figure``: the body frame's path in the world (x, y of the middle-link frame, from swim.h5, m) over the
  ramp and every cycle, beside nonlinear RFT's (``rft_model.predict.rft_motions``, the run's law): RFT's motion
  per cycle composed cycle after cycle from the DEM's pose at the first cycle start (the end of the ramp), so
  the two start together and any drift apart is the difference per cycle. Heading ticks at every cycle start.
- ``show_run``: both for one run folder (``sandswim show RUN_DIR``), and the campaign report for every swim.

Neither enters a run: they read the run's files and can be redrawn at any time.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dem.io import atomic_path  # noqa: E402

MAX_FRAMES = 150
MAX_BYTES = 5_000_000  # an animation larger than this is drawn again with proportionally fewer frames
FPS = 15


class MissingRunFile(ValueError):
    """A run folder without the file a view needs (names the file)."""


def read_snapshots(path) -> dict:
    """snapshots.h5 as {step, time, body_pose, link_pose, slab_height, frames: [(position, speed), ...], attrs}."""
    path = Path(path)
    if not path.exists():
        raise MissingRunFile(f"{path}: no snapshots here (they stay on the machine that ran the run and are never "
                             "committed; or run.snapshot_frames = 0, or the run is older than snapshots)")
    try:
        with h5py.File(path, "r") as f:
            data = {k: f[k][()] for k in ("step", "time", "body_pose", "link_pose", "slab_height", "offset")}
            position, speed = f["position"][()], f["speed"][()]
            data["attrs"] = dict(f.attrs)
    except (OSError, KeyError) as err:
        raise MissingRunFile(f"{path}: not a readable snapshots file ({err})") from None
    off = data.pop("offset")
    data["frames"] = [(position[a:b], speed[a:b]) for a, b in zip(off[:-1], off[1:])]
    return data


def read_run(run_dir) -> tuple[dict, dict, dict]:
    """(config, summary, record) of a finished run folder; a missing or unreadable file is named."""
    d = Path(run_dir)
    out = []
    for name in ("config.json", "summary.json"):
        try:
            out.append(json.loads((d / name).read_text()))
        except FileNotFoundError:
            raise MissingRunFile(f"{d / name}: missing (not a finished run folder)") from None
        except (OSError, json.JSONDecodeError) as err:
            raise MissingRunFile(f"{d / name}: unreadable ({err})") from None
    try:
        with h5py.File(d / "swim.h5", "r") as f:
            record = {k: f["record"][k][()] for k in f["record"]}
    except FileNotFoundError:
        raise MissingRunFile(f"{d / 'swim.h5'}: missing (not a finished run folder)") from None
    except (OSError, KeyError) as err:
        raise MissingRunFile(f"{d / 'swim.h5'}: unreadable ({err})") from None
    return out[0], out[1], record


# ------------------------------------------------------------------------------------------------ the RFT path
def rft_world_path(law, gait, start_pose, cycles: int, body_length: float, steps: int = 200) -> np.ndarray:
    """Nonlinear RFT's middle-link frame in the world over ``cycles`` cycles from ``start_pose`` (m, m, rad):
    poses (cycles * steps + 1, 3)."""
    from rft_model.predict import rft_motions
    from swimmer import se2

    motion = rft_motions(law, [gait], steps)[0]
    scale = np.array([body_length, body_length, 1.0])
    one = motion.poses * scale  # g0^-1 g(tau), m
    out, start = [np.asarray(start_pose, float)[None]], np.asarray(start_pose, float)
    for _ in range(cycles):
        out.append(se2.compose(start, one[1:]))
        start = se2.compose(start, one[-1])
    return np.concatenate(out)


def path_figure(cfg: dict, summary: dict, record: dict, law, out_path) -> Path:
    """The body's path (DEM) beside nonlinear RFT's in the world frame (module docstring); returns the path."""
    from rft_model.laws import load_law
    from swimmer.gaits import make_gait

    law_obj = load_law(law) if isinstance(law, (str, Path)) else law
    g = cfg["gait"]
    gait = make_gait(g["name"], g["amplitude"], g["direction"])
    bl = 3 * cfg["robot"]["link_length"]
    steps, pose = np.asarray(record["step"]), np.asarray(record["pose"])
    ramp, spc, cycles = summary["ramp_steps"], summary["steps_per_cycle"], summary["cycles"]
    starts = [int(np.flatnonzero(steps == ramp + k * spc)[0]) for k in range(cycles + 1)
              if np.any(steps == ramp + k * spc)]
    rft = rft_world_path(law_obj, gait, pose[starts[0]], cycles, bl)

    # equal aspect: the figure takes the paths' own proportions (a wide, flat butterfly path leaves no empty half),
    # and the legend goes below the axes, off the paths
    ptp = np.ptp(np.r_[pose[:, :2], rft[:, :2]], axis=0)
    span = ptp + 0.02 * bl
    fig, ax = plt.subplots(figsize=(6.5, float(np.clip(5.2 * span[1] / span[0], 2.0, 6.0)) + 1.6),
                           layout="constrained")
    ax.plot(pose[: starts[0] + 1, 0], pose[: starts[0] + 1, 1], color="0.6", lw=1.2, label="DEM, ramp")
    ax.plot(pose[starts[0]:, 0], pose[starts[0]:, 1], color="k", lw=1.6, label="DEM body frame")
    ax.plot(rft[:, 0], rft[:, 1], color="tab:blue", ls="--", lw=1.4, label=f"nonlinear RFT ({law_obj.name})")
    extent = max(ptp.max(), 0.02 * bl)
    tick = 0.08 * extent
    for i in starts:
        x, y, t = pose[i]
        ax.plot([x, x + tick * np.cos(t)], [y, y + tick * np.sin(t)], color="k", lw=1)
    per = 200
    for k in range(cycles + 1):
        x, y, t = rft[k * per]
        ax.plot([x, x + tick * np.cos(t)], [y, y + tick * np.sin(t)], color="tab:blue", lw=1)
    ax.plot(*pose[starts[0], :2], "o", color="k", ms=4)
    ax.set(xlabel="x (m, world)", ylabel="y (m, world)", aspect="equal",
           title=f"{g['name']} gait, amplitude {g['amplitude']:g}, {g['direction']}, {g['frequency']:g} Hz: "
                 f"{cycles} cycle{'s' if cycles != 1 else ''}")
    ax.grid(alpha=0.3)
    fig.legend(loc="outside lower center", ncol=3, fontsize=8,
               title="middle-link frame; ticks: heading at each cycle start; RFT starts at the DEM pose after the "
                     "ramp", title_fontsize=7)
    out_path = Path(out_path)
    fig.savefig(out_path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out_path


# ------------------------------------------------------------------------------------------------ the animation
def _link_corners(pose, half):
    """Corners (4, 2) of a link's footprint: centre (x, y), heading, half extents (length, width)."""
    x, y, t = pose
    c, s = np.cos(t), np.sin(t)
    local = np.array([[-half[0], -half[1]], [half[0], -half[1]], [half[0], half[1]], [-half[0], half[1]]])
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def slice_animation(snapshots: dict, out_path, max_frames: int = MAX_FRAMES, fps: int = FPS, dpi: int = 72,
                    max_bytes: int = MAX_BYTES) -> Path:
    """The slice film (module docstring): GIF, or MP4 when ``out_path`` ends in .mp4 and ffmpeg exists (else a
    GIF beside it, with a warning). Drawn again with fewer frames when larger than ``max_bytes``. Returns the
    file written."""
    path = _draw_animation(snapshots, out_path, max_frames, fps, dpi)
    size = path.stat().st_size
    if size > max_bytes and max_frames > 10:
        path = _draw_animation(snapshots, out_path, max(10, int(max_frames * 0.9 * max_bytes / size)), fps, dpi)
    return path


def _draw_animation(snapshots: dict, out_path, max_frames: int, fps: int, dpi: int) -> Path:
    from matplotlib.animation import FFMpegWriter, PillowWriter
    from matplotlib.collections import EllipseCollection
    from matplotlib.patches import Polygon

    out_path = Path(out_path)
    if out_path.suffix == ".mp4" and shutil.which("ffmpeg") is None:
        out_path = out_path.with_suffix(".gif")
        print(f"sandswim: warning: no ffmpeg: writing {out_path} instead of an MP4")
    attrs = snapshots["attrs"]
    n = len(snapshots["frames"])
    if n == 0:
        raise MissingRunFile("snapshots.h5 holds no frames")
    pick = np.unique(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int))
    speeds = np.concatenate([snapshots["frames"][i][1] for i in pick])
    vmax = float(np.percentile(speeds, 99)) if speeds.size else 1.0
    vmax = vmax if vmax > 0 else 1.0
    length, width = np.asarray(attrs["bed_footprint"], float)
    d = float(attrs["particle_diameter"])
    half = np.asarray(attrs["link_half_extents"], float)
    body = np.asarray(snapshots["body_pose"], float)

    fig, ax = plt.subplots(figsize=(6.4, 5.0 * width / length + 1.0), layout="constrained")
    ax.set(xlim=(0, length), ylim=(0, width), aspect="equal", xlabel="x (m)", ylabel="y (m)")
    discs = EllipseCollection(widths=d, heights=d, angles=0, units="xy", offsets=np.zeros((0, 2)),
                              transOffset=ax.transData, cmap=plt.get_cmap("viridis", 12), edgecolors="none",
                              antialiaseds=False)
    discs.set_clim(0, vmax)
    ax.add_collection(discs)
    fig.colorbar(discs, ax=ax, shrink=0.8, label="particle speed (m/s)")
    links = [Polygon(np.zeros((4, 2)), closed=True, fc="tab:red", ec="k", lw=1, alpha=0.85, zorder=3)
             for _ in range(3)]
    for p in links:
        ax.add_patch(p)
    (trace,) = ax.plot([], [], color="w", lw=1.5, zorder=4)
    (trace_edge,) = ax.plot([], [], color="k", lw=2.8, zorder=3.5)
    title = ax.set_title("", fontsize=9)

    def draw(i):
        pos, speed = snapshots["frames"][i]
        discs.set_offsets(pos[:, :2])
        discs.set_widths(np.full(len(pos), d))
        discs.set_heights(np.full(len(pos), d))
        discs.set_array(speed)
        for k, p in enumerate(links):
            p.set_xy(_link_corners(snapshots["link_pose"][i, k], half[k]))
        trace.set_data(body[: i + 1, 0], body[: i + 1, 1])
        trace_edge.set_data(body[: i + 1, 0], body[: i + 1, 1])
        title.set_text(f"t = {snapshots['time'][i]:.3f} s (step {snapshots['step'][i]}): the slice at the robot's "
                       f"mid-height +- {d * 1e3:.0f} mm")
        return [discs, *links, trace, trace_edge, title]

    writer = FFMpegWriter(fps=fps) if out_path.suffix == ".mp4" else PillowWriter(fps=fps)
    try:
        with atomic_path(out_path, suffix=out_path.suffix) as tmp, writer.saving(fig, str(tmp), dpi=dpi):
            for i in pick:
                draw(int(i))
                writer.grab_frame()
    finally:
        plt.close(fig)
    return out_path


# ------------------------------------------------------------------------------------------------ one run
def show_run(run_dir, out_dir=None, law=None, animation: str = "gif", reuse: bool = False) -> dict:
    """Write the path plot (path.png) and the slice animation (slice.gif / .mp4) of one finished run folder.

    out_dir: default the run folder. law: the RFT law of the path plot (default the run's [rft].law). reuse: keep
    an animation newer than its snapshots.h5 (it depends on the run only). Returns {path_plot, animation,
    notes}; a run without snapshots gets the path plot and a note instead of an animation.
    """
    d = Path(run_dir)
    cfg, summary, record = read_run(d)
    out = Path(out_dir) if out_dir is not None else d
    out.mkdir(parents=True, exist_ok=True)
    result = {"path_plot": str(path_figure(cfg, summary, record, law or cfg["rft"]["law"], out / "path.png")),
              "animation": None, "notes": []}
    target = out / f"slice.{animation}"
    snap_path = d / "snapshots.h5"
    if reuse and target.exists() and snap_path.exists() and target.stat().st_mtime >= snap_path.stat().st_mtime:
        result["animation"] = str(target)
        return result
    try:
        result["animation"] = str(slice_animation(read_snapshots(snap_path), target))
    except MissingRunFile as err:
        result["notes"].append(str(err))
    return result
