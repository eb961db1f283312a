"""Connection fields to and from HDF5 (kept apart from the solvers; files are written atomically).

Layout of a connection file:
- datasets ``alpha1`` (N1,), ``alpha2`` (N2,) [rad]; ``A`` (N1, N2, 3, 2) with xi = A alpha_dot, rows (x, y,
  theta), columns (alpha1_dot, alpha2_dot), indexed [i(alpha1), j(alpha2)]; ``r2`` (N1, N2, 3) per-row R^2 of
  the plane fits (1 for exact connections); ``ccf`` (N1, N2, 3); ``beta`` (N1, N2, 3) the frame change from the
  middle-link frame, when not the middle frame; ``unconverged_shapes`` (M, 2) shapes whose balance failed.
- attributes: ``law`` (the law file JSON), ``law_name``, ``law_kind``, ``frame``, ``frame_json``, ``units``,
  ``convention``, ``directions``, ``max_residual``, ``n_unconverged``, ``created_by``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from .connection import ConnectionField

UNITS = "lengths in body lengths (BL, three link lengths); angles in radians; xi per unit shape rate"
CONVENTION = ("xi = A(alpha) alpha_dot (paper sign; sysplotter uses -A); A rows (x, y, theta), columns "
              "(alpha1_dot, alpha2_dot); arrays indexed [i(alpha1), j(alpha2)]; CCF = dA + [A1, A2]")


def write_connection(path, field: ConnectionField, ccf: np.ndarray, beta: np.ndarray | None = None) -> Path:
    path = Path(path)
    if path.parent and not path.parent.exists():
        raise ValueError(f"output directory {path.parent} does not exist")
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            f["alpha1"] = field.alpha1
            f["alpha2"] = field.alpha2
            f["A"] = field.A
            f["r2"] = field.r2
            f["ccf"] = ccf
            if beta is not None:
                f["beta"] = beta
            f["unconverged_shapes"] = np.asarray(field.unconverged_shapes, float).reshape(-1, 2)
            for name in ("alpha1", "alpha2"):
                f[name].attrs["units"] = "rad"
            f.attrs.update({
                "law": json.dumps(field.law), "law_name": str(field.law.get("name", "")),
                "law_kind": str(field.law.get("kind", "")), "frame": str(field.frame.get("frame", "")),
                "frame_json": json.dumps(field.frame), "units": UNITS, "convention": CONVENTION,
                "directions": int(field.directions), "max_residual": float(field.max_residual),
                "n_unconverged": int(field.n_unconverged), "created_by": "sandswim connection"})
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_connection(path) -> tuple[ConnectionField, dict]:
    """The field and the extra datasets (``ccf``, ``beta`` if present)."""
    with h5py.File(path, "r") as f:
        field = ConnectionField(alpha1=f["alpha1"][()], alpha2=f["alpha2"][()], A=f["A"][()], r2=f["r2"][()],
                                law=json.loads(f.attrs["law"]), frame=json.loads(f.attrs["frame_json"]),
                                directions=int(f.attrs["directions"]), max_residual=float(f.attrs["max_residual"]),
                                n_unconverged=int(f.attrs["n_unconverged"]),
                                unconverged_shapes=f["unconverged_shapes"][()])
        extra = {k: f[k][()] for k in ("ccf", "beta") if k in f}
    return field, extra
