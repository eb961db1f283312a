"""XDMF (version 3) index for a particle trajectory HDF5 file, so ParaView opens it as a time series.

One temporal collection; each frame is a Uniform grid with Polyvertex topology (one vertex per
particle), geometry XYZ from a hyperslab of ``/frames/position`` (frame i of a (T, N, 3)
dataset), and one point attribute per other field: per-frame fields by hyperslab of
``/frames/<field>``, static ones (radius, particle_id) straight from ``/particles/<field>``.
The XDMF file references the HDF5 file by its base name, so keep the two side by side.

:func:`check_xdmf` parses such a file and checks every HDF5 reference against the data file;
it is what the tests (and a suspicious user) run.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import h5py
import numpy as np

from dem.io import atomic_write_text


def _number_type(dtype: np.dtype) -> tuple[str, int]:
    dtype = np.dtype(dtype)
    if dtype.kind == "f":
        return "Float", dtype.itemsize
    if dtype.kind == "i":
        return "Int", dtype.itemsize
    if dtype.kind == "u":
        return "UInt", dtype.itemsize
    raise ValueError(f"no XDMF number type for dtype {dtype}")


def _data_item(dims: Sequence[int], dtype, reference: str) -> str:
    number, precision = _number_type(dtype)
    return (f'<DataItem Dimensions="{" ".join(map(str, dims))}" NumberType="{number}" '
            f'Precision="{precision}" Format="HDF">{reference}</DataItem>')


def _hyperslab(frame: int, n_frames: int, per_frame: Sequence[int], dtype, reference: str) -> str:
    rank = 1 + len(per_frame)
    start = [frame] + [0] * len(per_frame)
    stride = [1] * rank
    count = [1] + list(per_frame)
    selection = " ".join(map(str, start + stride + count))
    return (f'<DataItem ItemType="HyperSlab" Dimensions="{" ".join(map(str, per_frame))}" '
            f'Type="HyperSlab">'
            f'<DataItem Dimensions="3 {rank}" Format="XML">{selection}</DataItem>'
            + _data_item([n_frames] + list(per_frame), dtype, reference) + "</DataItem>")


def _attribute_type(per_frame: Sequence[int]) -> str:
    if len(per_frame) == 1:
        return "Scalar"
    if len(per_frame) == 2 and per_frame[1] == 3:
        return "Vector"
    raise ValueError(f"no XDMF attribute type for per-particle shape {tuple(per_frame[1:])}")


def xdmf_text(h5_name: str, times: Sequence[float], frame_fields: dict[str, tuple[tuple, np.dtype]],
              static_fields: dict[str, tuple[tuple, np.dtype]]) -> str:
    """XDMF text for ``len(times)`` frames of ``h5_name``.

    ``frame_fields``: name -> (per-frame shape (N,) or (N, 3), dtype) of ``/frames/<name>``;
    must contain ``position``. ``static_fields``: name -> (shape, dtype) of ``/particles/<name>``.
    """
    if "position" not in frame_fields:
        raise ValueError("an XDMF particle series needs the 'position' field")
    n_frames = len(times)
    n_particles = frame_fields["position"][0][0]
    lines = ['<?xml version="1.0" ?>', '<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>',
             '<Xdmf Version="3.0">', "<Domain>",
             '<Grid Name="particles" GridType="Collection" CollectionType="Temporal">']
    for i, t in enumerate(times):
        lines.append(f'<Grid Name="frame_{i:06d}" GridType="Uniform">')
        lines.append(f'<Time Value="{float(t)!r}"/>')
        lines.append(f'<Topology TopologyType="Polyvertex" NumberOfElements="{n_particles}" '
                     f'NodesPerElement="1"/>')
        shape, dtype = frame_fields["position"]
        lines.append('<Geometry GeometryType="XYZ">'
                     + _hyperslab(i, n_frames, shape, dtype, f"{h5_name}:/frames/position")
                     + "</Geometry>")
        for name, (shape, dtype) in frame_fields.items():
            if name == "position":
                continue
            lines.append(f'<Attribute Name="{name}" AttributeType="{_attribute_type(shape)}" '
                         'Center="Node">'
                         + _hyperslab(i, n_frames, shape, dtype, f"{h5_name}:/frames/{name}")
                         + "</Attribute>")
        for name, (shape, dtype) in static_fields.items():
            lines.append(f'<Attribute Name="{name}" AttributeType="{_attribute_type(shape)}" '
                         'Center="Node">' + _data_item(shape, dtype, f"{h5_name}:/particles/{name}")
                         + "</Attribute>")
        lines.append("</Grid>")
    lines += ["</Grid>", "</Domain>", "</Xdmf>", ""]
    return "\n".join(lines)


def write_xdmf(xdmf_path: str | os.PathLike, h5: str | os.PathLike | h5py.File) -> Path:
    """(Re)write the XDMF index of the trajectory file ``h5`` (a path or an open file) atomically."""
    if isinstance(h5, h5py.File):
        h5_name = Path(h5.filename).name
        times, frame_fields, static_fields = _layout(h5)
    else:
        h5_name = Path(h5).name
        with h5py.File(h5, "r") as f:
            times, frame_fields, static_fields = _layout(f)
    text = xdmf_text(h5_name, times, frame_fields, static_fields)
    xdmf_path = Path(xdmf_path)
    atomic_write_text(xdmf_path, text)
    return xdmf_path


def _layout(f: h5py.File):
    times = f["frames/time"][()]
    frame_fields = {name: (ds.shape[1:], ds.dtype) for name, ds in f["frames"].items()
                    if name not in ("time", "step")}
    static_fields = {name: (ds.shape, ds.dtype) for name, ds in f["particles"].items()}
    return times, frame_fields, static_fields


class XdmfError(ValueError):
    """An XDMF file is malformed or references HDF5 data that does not exist or does not fit."""


def check_xdmf(xdmf_path: str | os.PathLike) -> dict:
    """Parse ``xdmf_path`` and resolve every HDF5 reference; raise :class:`XdmfError` if broken.

    Checks: well-formed XML with an ``Xdmf/Domain`` and a temporal collection; every grid has
    Polyvertex topology with N elements, a Time, XYZ geometry; every HDF ``DataItem`` names an
    existing dataset whose shape equals the item's Dimensions; hyperslab selections lie inside
    their source and select as many values as their Dimensions say; geometry has N x 3 values
    and each attribute N (scalar) or N x 3 (vector). Returns ``{"n_frames", "n_particles",
    "times", "attributes"}``.
    """
    xdmf_path = Path(xdmf_path)
    try:
        root = ET.parse(xdmf_path).getroot()
    except ET.ParseError as exc:
        raise XdmfError(f"{xdmf_path}: not well-formed XML: {exc}") from exc
    if root.tag != "Xdmf":
        raise XdmfError(f"{xdmf_path}: root element is {root.tag!r}, not 'Xdmf'")
    collection = root.find("Domain/Grid")
    if collection is None or collection.get("CollectionType") != "Temporal":
        raise XdmfError(f"{xdmf_path}: no temporal collection Domain/Grid")
    grids = collection.findall("Grid")
    times: list[float] = []
    attribute_names: set[str] = set()
    n_particles = None
    open_files: dict[str, h5py.File] = {}
    try:
        for grid in grids:
            name = grid.get("Name")
            topology = grid.find("Topology")
            if topology is None or topology.get("TopologyType") != "Polyvertex":
                raise XdmfError(f"{xdmf_path}: grid {name}: topology is not Polyvertex")
            n = int(topology.get("NumberOfElements"))
            if n_particles is None:
                n_particles = n
            elif n != n_particles:
                raise XdmfError(f"{xdmf_path}: grid {name}: {n} elements, first grid had {n_particles}")
            time = grid.find("Time")
            if time is None:
                raise XdmfError(f"{xdmf_path}: grid {name}: no Time")
            times.append(float(time.get("Value")))
            geometry = grid.find("Geometry")
            if geometry is None or geometry.get("GeometryType") != "XYZ":
                raise XdmfError(f"{xdmf_path}: grid {name}: no XYZ geometry")
            size = _resolve(geometry.find("DataItem"), xdmf_path, open_files, f"{name}/Geometry")
            if size != n * 3:
                raise XdmfError(f"{xdmf_path}: grid {name}: geometry has {size} values, not {n} x 3")
            for attribute in grid.findall("Attribute"):
                aname = attribute.get("Name")
                attribute_names.add(aname)
                size = _resolve(attribute.find("DataItem"), xdmf_path, open_files, f"{name}/{aname}")
                expected = {"Scalar": n, "Vector": 3 * n}.get(attribute.get("AttributeType"))
                if size != expected:
                    raise XdmfError(f"{xdmf_path}: grid {name}: attribute {aname} has {size} values, "
                                    f"expected {expected}")
    finally:
        for f in open_files.values():
            f.close()
    return {"n_frames": len(grids), "n_particles": n_particles, "times": times,
            "attributes": sorted(attribute_names)}


def _dims(item: ET.Element) -> list[int]:
    return [int(v) for v in item.get("Dimensions", "").split()]


def _resolve(item: ET.Element | None, xdmf_path: Path, open_files: dict, where: str) -> int:
    """Check one DataItem (plain HDF or hyperslab); return the number of values it yields."""
    if item is None:
        raise XdmfError(f"{xdmf_path}: {where}: no DataItem")
    if item.get("ItemType") == "HyperSlab":
        children = item.findall("DataItem")
        if len(children) != 2 or children[0].get("Format") != "XML":
            raise XdmfError(f"{xdmf_path}: {where}: hyperslab needs a selection and a source")
        selection = np.array(children[0].text.split(), dtype=np.int64)
        source_dims = _dims(children[1])
        rank = len(source_dims)
        if selection.size != 3 * rank or _dims(children[0]) != [3, rank]:
            raise XdmfError(f"{xdmf_path}: {where}: selection is not 3 x {rank}")
        start, stride, count = selection.reshape(3, rank)
        if np.any(start < 0) or np.any(stride < 1) or np.any(start + (count - 1) * stride >= source_dims):
            raise XdmfError(f"{xdmf_path}: {where}: hyperslab {selection.tolist()} outside the "
                            f"source of dimensions {source_dims}")
        _resolve(children[1], xdmf_path, open_files, where)
        if int(np.prod(count)) != int(np.prod(_dims(item))):
            raise XdmfError(f"{xdmf_path}: {where}: hyperslab selects {int(np.prod(count))} "
                            f"values but declares dimensions {_dims(item)}")
        return int(np.prod(count))
    if item.get("Format") != "HDF":
        raise XdmfError(f"{xdmf_path}: {where}: DataItem format {item.get('Format')!r} is not HDF")
    file_name, _, dataset = (item.text or "").strip().partition(":")
    h5_path = (xdmf_path.parent / file_name).resolve()
    if str(h5_path) not in open_files:
        try:
            open_files[str(h5_path)] = h5py.File(h5_path, "r")
        except OSError as exc:
            raise XdmfError(f"{xdmf_path}: {where}: cannot open {file_name!r}: {exc}") from exc
    f = open_files[str(h5_path)]
    if dataset not in f or not isinstance(f[dataset], h5py.Dataset):
        raise XdmfError(f"{xdmf_path}: {where}: {file_name}:{dataset} is not a dataset")
    if list(f[dataset].shape) != _dims(item):
        raise XdmfError(f"{xdmf_path}: {where}: {file_name}:{dataset} has shape "
                        f"{f[dataset].shape}, the XDMF says {_dims(item)}")
    number, precision = _number_type(f[dataset].dtype)
    if item.get("NumberType", "Float") != number or int(item.get("Precision", 4)) != precision:
        raise XdmfError(f"{xdmf_path}: {where}: {dataset} is {f[dataset].dtype}, the XDMF says "
                        f"{item.get('NumberType')} {item.get('Precision')}")
    return int(np.prod(f[dataset].shape))
