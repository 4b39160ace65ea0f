"""``ensemble export --format vtk``: the snapshots of a realization as a ParaView time series.

One ``.vtu`` (VTK unstructured grid, written by meshio) per snapshot and a ``.pvd`` collection that
lists them with their time, so ParaView plays the compaction as a film. In each ``.vtu``:

- points: the particle centres, in the order of the particle id, then the six corners of the walls
  and the piston. Point data: ``particle`` (the id; -1 for a wall corner), ``r_mm`` and
  ``r_core_mm`` (0 at a wall corner, so a Glyph scaled by ``r_mm`` draws nothing there);
- line cells: first the bars, then the four walls (floor, left, right, piston at its height).
  Cell data: ``kind`` (0 bar, 1 wall), ``bar_type`` (:data:`BAR_TYPE_CODES`: 0 none (virtual),
  1 binder, 2 core; -1 wall), ``force_N`` (compressive positive; NaN on a wall), ``length_mm``,
  ``tension`` (1 where a contact is in tension and acts as a virtual bar), ``wall``
  (:data:`WALL_CODES`; -1 on a bar);
- field data: ``TimeValue`` (s, the time ParaView shows), ``compaction_degree``, ``snapshot`` (the
  requested degree), ``piston_mm`` and ``vertical_pressure_MPa``.

The time of a snapshot is ``compaction_degree h0 / velocity`` (the piston moves at constant speed);
a directory whose config is lost gets its compaction degree as the time.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ensemble.io import atomic_write_bytes
from ensemble.snapshots import Film, Frame
from ensemble.tables import BAR_TYPES

__all__ = ["BAR_TYPE_CODES", "WALL_CODES", "frame_mesh", "export_vtk", "vtk_stem"]

BAR_TYPE_CODES = {name: code for code, name in enumerate(BAR_TYPES)}  # none 0, binder 1, core 2
WALL_CODES = {"floor": 0, "left": 1, "right": 2, "piston": 3}


def frame_mesh(frame: Frame, width_mm: float, h0_mm: float):
    """The :class:`meshio.Mesh` of one snapshot (see the module docstring for its fields)."""
    import meshio

    p = frame.particles
    ids = p.index.to_numpy(np.int64)
    n = len(ids)
    top = frame.piston_mm
    corners = np.array(
        [[0.0, h0_mm], [0.0, 0.0], [width_mm, 0.0], [width_mm, h0_mm], [0.0, top], [width_mm, top]]
    )
    points = np.zeros((n + len(corners), 3))
    points[:n, 0] = p["x_mm"].to_numpy(float)
    points[:n, 1] = p["y_mm"].to_numpy(float)
    points[n:, :2] = corners
    point_of = np.full(int(ids.max()) + 1 if n else 0, -1, np.int64)
    point_of[ids] = np.arange(n)

    b = frame.bars
    bars = np.stack([point_of[b["i"].to_numpy(np.int64)], point_of[b["j"].to_numpy(np.int64)]], 1)
    c = n + np.arange(len(corners))  # the corner points: left top, left floor, right floor, ...
    walls = np.array([[c[1], c[2]], [c[1], c[0]], [c[2], c[3]], [c[4], c[5]]], np.int64)
    wall_length = np.array([width_mm, h0_mm, h0_mm, width_mm])
    nb, nw = len(bars), len(walls)
    tension = b["tension"].to_numpy(bool) if "tension" in b else np.zeros(nb, bool)
    cell_data = {
        "kind": [np.zeros(nb, np.int8), np.ones(nw, np.int8)],
        "bar_type": [
            b["bar_type"].map(BAR_TYPE_CODES).to_numpy(np.int8),
            np.full(nw, -1, np.int8),
        ],
        "force_N": [b["force_N"].to_numpy(np.float64), np.full(nw, np.nan)],
        "length_mm": [b["length_mm"].to_numpy(np.float64), wall_length],
        "tension": [tension.astype(np.int8), np.zeros(nw, np.int8)],
        "wall": [np.full(nb, -1, np.int8), np.array(list(WALL_CODES.values()), np.int8)],
    }
    point_data = {
        "particle": np.concatenate([ids, np.full(len(corners), -1, np.int64)]),
        "r_mm": np.concatenate([p["r_mm"].to_numpy(float), np.zeros(len(corners))]),
        "r_core_mm": np.concatenate([p["r_core_mm"].to_numpy(float), np.zeros(len(corners))]),
    }
    field_data = {
        "TimeValue": np.array([frame.time_s]),
        "compaction_degree": np.array([frame.compaction_degree]),
        "snapshot": np.array([frame.snapshot]),
        "piston_mm": np.array([frame.piston_mm]),
        "vertical_pressure_MPa": np.array([frame.pressure_MPa]),
    }
    return meshio.Mesh(
        points,
        [("line", bars.reshape(-1, 2)), ("line", walls)],
        point_data=point_data,
        cell_data=cell_data,
        field_data=field_data,
    )


def vtk_stem(film: Film) -> str:
    """``<scene>[_<case>]_r<realization>``, safe as a file name."""
    parts = [film.scene] + ([film.case] if film.case else []) + [f"r{film.realization}"]
    return re.sub(r"[^A-Za-z0-9.=_-]+", "_", "_".join(parts)).strip("_")


def export_vtk(film: Film, out: str | Path, progress: Callable[[int], None] | None = None) -> Path:
    """Write ``out/<stem>.pvd`` and one ``out/<stem>/<stem>_NNNN.vtu`` per frame; return the
    ``.pvd``.

    The ``.vtu`` files go first and the ``.pvd`` last, atomically, so a collection that exists
    lists only complete files. ``progress(k)`` is called after each frame.
    """
    import meshio

    out = Path(out)
    stem = vtk_stem(film)
    folder = out / stem
    folder.mkdir(parents=True, exist_ok=True)
    collection = ET.Element("Collection")
    for k, frame in enumerate(film.frames):
        name = f"{stem}_{k:04d}.vtu"
        mesh = frame_mesh(frame, film.width_mm, film.h0_mm)
        tmp = folder / f".{name}.tmp.vtu"
        meshio.write(tmp, mesh, file_format="vtu")
        _add_field_data(tmp, mesh.field_data)
        tmp.replace(folder / name)
        time = frame.time_s if math.isfinite(frame.time_s) else frame.compaction_degree
        ET.SubElement(
            collection,
            "DataSet",
            timestep=repr(float(time)),
            group="",
            part="0",
            file=f"{stem}/{name}",
        )
        if progress is not None:
            progress(k + 1)
    for stale in folder.glob(f"{stem}_*.vtu"):  # frames of an earlier, longer export
        index = stale.stem.rpartition("_")[2]
        if index.isdigit() and int(index) >= len(film.frames):
            stale.unlink()
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    root.append(collection)
    ET.indent(root)
    pvd = out / f"{stem}.pvd"
    atomic_write_bytes(pvd, ET.tostring(root, encoding="utf-8", xml_declaration=True) + b"\n")
    return pvd


def _add_field_data(path: Path, field_data: dict[str, np.ndarray]) -> None:
    """Put ``field_data`` into the ``.vtu`` at ``path`` as a VTK ``<FieldData>`` block.

    meshio 5 reads a ``.vtu``'s field data but does not write it; ParaView takes the time of a
    dataset from its ``TimeValue`` field. The values are one double each, written as ASCII
    with 17 significant digits (exact for a double) beside meshio's binary arrays.
    """
    tree = ET.parse(path)
    grid = tree.getroot().find("UnstructuredGrid")
    block = ET.Element("FieldData")
    for name, values in field_data.items():
        values = np.asarray(values, np.float64).ravel()
        array = ET.SubElement(
            block,
            "DataArray",
            type="Float64",
            Name=name,
            NumberOfTuples=str(len(values)),
            format="ascii",
        )
        array.text = " ".join(repr(float(v)) for v in values)
    grid.insert(0, block)
    tree.write(path, encoding="utf-8", xml_declaration=True)
