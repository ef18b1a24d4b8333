"""PLY point clouds: a binary writer with per-point properties and a header check that catches cut-off files.

open3d reads a PLY whose data stops early without an error (it warns and
returns what it got, or garbage), and cannot write an empty cloud, so both
ends are handled here: :func:`write_points_ply` writes little-endian binary
PLY directly, and :func:`ply_layout` reads a header and the number of bytes
(binary) or lines (ASCII) its elements need, so a reader can refuse a file
that holds less.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

_PLY_TYPES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
    "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8,
}  # fmt: skip
_NUMPY_TO_PLY = {"f4": "float", "f8": "double", "u1": "uchar", "i1": "char", "i4": "int", "u4": "uint",
                 "i2": "short", "u2": "ushort"}


@dataclass(frozen=True)
class PlyLayout:
    """What a PLY header declares."""

    format: str
    """``ascii``, ``binary_little_endian`` or ``binary_big_endian``."""
    vertices: int
    vertex_properties: tuple[str, ...]
    header_bytes: int
    data_bytes: int | None
    """Bytes the elements need (binary formats without list properties), else None."""
    data_lines: int
    """Lines the elements need (ASCII)."""


def ply_layout(path: Path) -> PlyLayout | None:
    """The layout a PLY header declares, or None if ``path`` does not start with a PLY header."""
    with Path(path).open("rb") as fh:
        if fh.readline().strip() != b"ply":
            return None
        fmt, elements, current = None, [], None
        for _ in range(10000):
            line = fh.readline()
            if not line:
                return None
            words = line.decode("ascii", errors="replace").split()
            if not words:
                continue
            if words[0] == "format" and len(words) >= 2:
                fmt = words[1]
            elif words[0] == "element" and len(words) == 3:
                if not words[2].isdigit():
                    return None
                current = [words[1], int(words[2]), [], 0, False]  # name, count, props, row bytes, has list
                elements.append(current)
            elif words[0] == "property" and current is not None:
                current[2].append(words[-1])
                if words[1] == "list":
                    current[4] = True
                else:
                    current[3] += _PLY_TYPES.get(words[1], 0)
            elif words[0] == "end_header":
                break
        else:
            return None
        header = fh.tell()
    vertex = next((e for e in elements if e[0] == "vertex"), None)
    if fmt is None or vertex is None:
        return None
    binary = fmt.startswith("binary")
    sized = binary and not any(e[4] for e in elements)
    return PlyLayout(
        format=fmt,
        vertices=vertex[1],
        vertex_properties=tuple(vertex[2]),
        header_bytes=header,
        data_bytes=sum(e[1] * e[3] for e in elements) if sized else None,
        data_lines=sum(e[1] for e in elements),
    )


def ply_is_complete(path: Path, layout: PlyLayout) -> bool:
    """Whether the file holds all the data its header declares (bytes for binary, lines for ASCII)."""
    size = Path(path).stat().st_size - layout.header_bytes
    if layout.data_bytes is not None:
        return size >= layout.data_bytes
    if layout.format == "ascii":
        with Path(path).open("rb") as fh:
            fh.seek(layout.header_bytes)
            lines = sum(1 for line in fh if line.strip())
        return lines >= layout.data_lines
    return True


def write_points_ply(
    path: Path, points: np.ndarray, colours: np.ndarray | None = None, properties: Mapping[str, np.ndarray] = {},
    comment: str = "",
) -> None:
    """Binary little-endian PLY: double x, y, z, optional uchar red, green, blue (``colours`` in [0, 1])
    and one scalar vertex property per entry of ``properties`` (its dtype kept).

    Positions are written at full precision, so that a cloud read back is the cloud written: points mode on
    ``--load-config``'s files counts what it counted (float32 had moved a count by one), and a scene far from
    its frame's origin (georeferenced poses) keeps its millimetres."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    if colours is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    columns = {name: np.asarray(values).reshape(-1) for name, values in properties.items()}
    for name, values in columns.items():
        if len(values) != len(points):
            raise ValueError(f"property {name} has {len(values)} values for {len(points)} points")
        fields.append((name, values.dtype.newbyteorder("<").str))
    vertex = np.empty(len(points), dtype=fields)
    for k, axis in enumerate("xyz"):
        vertex[axis] = points[:, k]
    if colours is not None:
        rgb = np.round(np.clip(np.asarray(colours, dtype=np.float64).reshape(-1, 3), 0.0, 1.0) * 255).astype(np.uint8)
        for k, channel in enumerate(("red", "green", "blue")):
            vertex[channel] = rgb[:, k]
    for name, values in columns.items():
        vertex[name] = values
    lines = ["ply", "format binary_little_endian 1.0"]
    if comment:
        lines.append(f"comment {comment}")
    lines.append(f"element vertex {len(points)}")
    for name, dtype in fields:
        lines.append(f"property {_NUMPY_TO_PLY[np.dtype(dtype).str[1:]]} {name}")
    lines.append("end_header")
    with open(path, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        fh.write(vertex.tobytes())
