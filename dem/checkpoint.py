"""Exact checkpoints of a DEM run, with room for the caller's own state.

A checkpoint holds everything the engine's device state exports (``state.to_numpy()``, in
memory order, dtypes unchanged, uncompressed) so that a run split by a restart equals the
unsplit run bitwise, plus the run loop's step counter and time, plus ``extra_state``: named
arrays and scalars of the caller (e.g. the robot's momentum and gait phase), restored as given.

File format (HDF5, format ``sandswim-dem-checkpoint``, version 1):

- root attributes: ``format``, ``format_version``, ``step`` (int64, steps done), ``time`` [s],
  ``model`` (canonical JSON of the model, may be empty), ``created_utc``.
- group ``/state``: one dataset per entry of ``state.to_numpy()`` (0-d datasets for scalars).
- group ``/extra``: the caller's ``extra_state``: numpy arrays and numeric lists as datasets (read
  back as numpy arrays), lists of strings as string datasets (read back as lists of str), ``int``,
  ``float``, ``bool``, ``str`` and ``None`` values as attributes of ``/extra``, nested dicts as
  subgroups.

Files are written atomically (temporary name + rename): an interrupted write leaves the previous
checkpoint in place.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
from pathlib import Path
from typing import Any, Mapping

import h5py
import numpy as np

from dem.io import atomic_path, check_writable_file

CHECKPOINT_FORMAT = "sandswim-dem-checkpoint"
CHECKPOINT_FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint file is missing, corrupt, of another format or for another model."""


@dataclasses.dataclass
class Checkpoint:
    state: dict[str, np.ndarray]
    step: int
    time: float
    model_json: str
    extra_state: dict[str, Any]


def write_checkpoint(path: str | os.PathLike, state: Mapping[str, np.ndarray], *, step: int,
                     time: float, model_json: str = "",
                     extra_state: Mapping[str, Any] | None = None) -> Path:
    """Write a checkpoint atomically; returns its path."""
    path = check_writable_file(path, what="checkpoint file")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = CHECKPOINT_FORMAT
            f.attrs["format_version"] = CHECKPOINT_FORMAT_VERSION
            f.attrs["step"] = np.int64(step)
            f.attrs["time"] = np.float64(time)
            f.attrs["model"] = model_json
            f.attrs["created_utc"] = datetime.datetime.now(datetime.timezone.utc).isoformat()
            group = f.create_group("state")
            for name, value in state.items():
                group.create_dataset(name, data=np.asarray(value))
            _write_extra(f.create_group("extra"), extra_state or {}, "extra_state")
    return path


def read_checkpoint(path: str | os.PathLike, *, model_json: str | None = None) -> Checkpoint:
    """Read a checkpoint; with ``model_json`` it must have been written for that model."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise CheckpointError(f"checkpoint {str(path)!r} is not a readable HDF5 file ({exc})") from exc
    with f:
        fmt = _text(f.attrs.get("format"))
        if fmt != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{str(path)!r} is not a sandswim checkpoint (format {fmt!r})")
        version = int(f.attrs.get("format_version", -1))
        if version != CHECKPOINT_FORMAT_VERSION:
            raise CheckpointError(f"checkpoint {str(path)!r} has format_version {version}; this "
                                  f"code reads {CHECKPOINT_FORMAT_VERSION}")
        stored_model = _text(f.attrs.get("model")) or ""
        if model_json is not None and stored_model and stored_model != model_json:
            raise CheckpointError(f"checkpoint {str(path)!r} was written for other model "
                                  "parameters than the engine it is loaded into")
        try:
            state = {name: ds[()] for name, ds in f["state"].items()}
            extra = _read_extra(f["extra"]) if "extra" in f else {}
        except (OSError, KeyError) as exc:
            raise CheckpointError(f"checkpoint {str(path)!r} is corrupt: {exc}") from exc
        return Checkpoint(state=state, step=int(f.attrs["step"]), time=float(f.attrs["time"]),
                          model_json=stored_model, extra_state=extra)


def _write_extra(group: h5py.Group, extra: Mapping[str, Any], where: str) -> None:
    for name, value in extra.items():
        if not isinstance(name, str) or not name or "/" in name:
            raise ValueError(f"{where}: key {name!r} must be a non-empty string without '/'")
        if isinstance(value, Mapping):
            _write_extra(group.create_group(name), value, f"{where}[{name!r}]")
        elif isinstance(value, (bool, np.bool_)):
            group.attrs[name] = np.bool_(value)
        elif isinstance(value, (int, np.integer)):
            group.attrs[name] = np.int64(value)
        elif isinstance(value, (float, np.floating)):
            group.attrs[name] = np.float64(value)
        elif isinstance(value, str):
            group.attrs[name] = value
        elif value is None:
            group.attrs[name] = h5py.Empty("f8")  # read back as None
        elif isinstance(value, (np.ndarray, list, tuple)):
            array = np.asarray(value)
            if array.dtype.kind == "U":  # strings: variable-length UTF-8, read back as a list of str
                ds = group.create_dataset(name, data=array.astype(object), dtype=h5py.string_dtype())
                ds.attrs["__str_list__"] = True
                continue
            if array.dtype == object:
                raise ValueError(f"{where}[{name!r}]: arrays must be numeric or all strings")
            group.create_dataset(name, data=array)
        else:
            raise ValueError(f"{where}[{name!r}]: unsupported type {type(value).__name__}; use "
                             "numpy arrays, int, float, bool, str or dicts of these")


def _read_extra(group: h5py.Group) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in group.attrs.items():
        if isinstance(value, h5py.Empty):
            value = None
        elif isinstance(value, bytes):
            value = value.decode("utf-8")
        elif isinstance(value, np.bool_):
            value = bool(value)
        elif isinstance(value, np.integer):
            value = int(value)
        elif isinstance(value, np.floating):
            value = float(value)
        out[name] = value
    for name, item in group.items():
        if isinstance(item, h5py.Group):
            out[name] = _read_extra(item)
        elif item.attrs.get("__str_list__", False):
            out[name] = [v.decode("utf-8") if isinstance(v, bytes) else str(v)
                         for v in np.atleast_1d(item[()]).tolist()]
        else:
            out[name] = item[()]
    return out


def _text(value: Any) -> str | None:
    if isinstance(value, bytes):
        return value.decode("utf-8")
    return None if value is None else str(value)
