"""POLYDATA bodies (OpenIGTLink specification, POLYDATA, protocol 2): points and VTK-style cell arrays.

Layout, big-endian::

    u32 npoints | u32 nvertices, size_vertices | u32 nlines, size_lines | u32 npolygons, size_polygons
    | u32 nstrips, size_strips | u32 nattributes | f32 points[npoints][3] (mm)
    | u32 vertices[size_vertices / 4] | lines | polygons | strips | attributes

Each cell array is VTK's flat ``[n, i_0 .. i_{n-1}, n, ...]``. Every count is checked against the
body before anything is read, every cell against its array and every index against ``npoints``.
Attributes (per-point or per-cell scalars, normals, colours) are kept as raw bytes, not decoded.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from trocar._validation import check_array
from trocar.errors import ValidationError
from trocar.io.igtl._errors import MalformedBodyError

_HEAD = struct.Struct(">10I")
_EMPTY = np.zeros(0, dtype=np.uint32)


@njit(cache=True)
def _cell_count(cells, npoints):  # pragma: no cover - numba
    """Number of cells of a flat cell array, or -1 (overrun), -2 (index out of range)."""
    i, n, count = 0, cells.shape[0], 0
    while i < n:
        m = cells[i]
        if m > n - i - 1:
            return -1
        for j in range(i + 1, i + 1 + m):
            if cells[j] >= npoints:
                return -2
        i += m + 1
        count += 1
    return count


@dataclass(frozen=True)
class PolyData:
    """A surface mesh: ``points`` (N, 3) mm; cell arrays in VTK's flat form (uint32)."""

    points: np.ndarray
    polygons: np.ndarray = field(default_factory=lambda: _EMPTY)
    lines: np.ndarray = field(default_factory=lambda: _EMPTY)
    vertices: np.ndarray = field(default_factory=lambda: _EMPTY)
    strips: np.ndarray = field(default_factory=lambda: _EMPTY)
    attributes_raw: bytes = b""
    n_attributes: int = 0
    TYPE = "POLYDATA"

    @classmethod
    def from_triangles(cls, points, triangles) -> PolyData:
        P = check_array(points, "points", (None, 3))
        tri = np.asarray(triangles)
        if tri.ndim != 2 or tri.shape[1] != 3 or (tri.size and (tri.min() < 0 or tri.max() >= len(P))):
            raise ValidationError(f"Expected triangles of shape (M, 3) indexing {len(P)} points, got shape {tri.shape}")
        cells = np.hstack([np.full((len(tri), 1), 3), tri]).astype(np.uint32).reshape(-1)
        return cls(P, cells)

    @property
    def triangles(self) -> np.ndarray:
        """The polygons as (M, 3) indices when every polygon is a triangle."""
        c = np.asarray(self.polygons, dtype=np.int64)
        if c.size % 4 or (c.size and np.any(c[::4] != 3)):
            raise ValidationError("Expected every polygon to be a triangle")
        return c.reshape(-1, 4)[:, 1:]

    def pack(self) -> bytes:
        P = check_array(self.points, "points", (None, 3))
        arrays = []
        head = [len(P)]
        for name in ("vertices", "lines", "polygons", "strips"):
            c = np.asarray(getattr(self, name), dtype=np.uint32).reshape(-1)
            k = _cell_count(c, len(P))
            if k < 0:
                raise ValidationError(f"Expected {name} to be a VTK cell array indexing {len(P)} points")
            head += [k, 4 * c.size]
            arrays.append(c.astype(">u4").tobytes())
        head.append(self.n_attributes)
        return _HEAD.pack(*head) + P.astype(">f4").tobytes() + b"".join(arrays) + bytes(self.attributes_raw)

    @classmethod
    def unpack(cls, content) -> PolyData:
        n = len(content)
        if n < _HEAD.size:
            raise MalformedBodyError(f"Expected a POLYDATA body of at least {_HEAD.size} bytes, got {n}")
        h = _HEAD.unpack_from(content, 0)
        npoints, sizes, n_attr = h[0], h[2:9:2], h[9]
        counts = h[1:9:2]
        need = _HEAD.size + 12 * npoints + sum(sizes)
        if need > n or any(s % 4 for s in sizes):
            raise MalformedBodyError(
                f"Expected POLYDATA sections ({npoints} points, cell arrays {list(sizes)} bytes) within {n} bytes"
            )
        pos = _HEAD.size
        pts = np.frombuffer(content, dtype=">f4", count=3 * npoints, offset=pos).astype(np.float64).reshape(npoints, 3)
        if not np.all(np.isfinite(pts)):
            raise MalformedBodyError("Expected finite POLYDATA points")
        pos += 12 * npoints
        cells = []
        for name, count, size in zip(("vertices", "lines", "polygons", "strips"), counts, sizes):
            c = np.frombuffer(content, dtype=">u4", count=size // 4, offset=pos).astype(np.uint32)
            pos += size
            k = _cell_count(c, npoints)
            if k != count:
                why = {-1: "a cell overruns the array", -2: "an index is beyond npoints"}.get(k, f"{k} cells")
                raise MalformedBodyError(f"Expected {count} POLYDATA {name}, got {why}")
            cells.append(c)
        if n_attr == 0 and pos != n:
            raise MalformedBodyError(f"Expected no bytes after the POLYDATA cells without attributes, got {n - pos}")
        v, l_, p, s = cells
        return cls(pts, p, l_, v, s, bytes(content[pos:]), n_attr)


def mesh_grid(points_grid, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate a (rows, cols, 3) grid of surface points (e.g. a tracked surface's ROI points).

    Every ``stride``-th row and column is kept; each grid cell gives two triangles. Cells with a
    non-finite corner are left out (the points stay, so indices do not shift). Returns
    ``(points (N, 3), triangles (M, 3))``.
    """
    G = np.asarray(points_grid, dtype=np.float64)
    if G.ndim != 3 or G.shape[2] != 3 or G.shape[0] < 2 or G.shape[1] < 2:
        raise ValidationError(f"Expected points_grid of shape (rows >= 2, cols >= 2, 3), got {G.shape}")
    if int(stride) < 1:
        raise ValidationError(f"Expected stride >= 1, got {stride!r}")
    G = G[:: int(stride), :: int(stride)]
    r, c = G.shape[:2]
    idx = np.arange(r * c).reshape(r, c)
    a, b, d, e = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tri = np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, e], 1)])
    P = G.reshape(-1, 3)
    ok = np.all(np.isfinite(P), axis=1)
    tri = tri[np.all(ok[tri], axis=1)]
    return np.where(ok[:, None], P, 0.0), tri


def mesh_points(points) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate scattered surface points (N, 3), e.g. a tracked patch that is not a whole grid.

    The points are projected on their best-fit plane (the two leading principal axes) and triangulated
    there (Delaunay, ``scipy.spatial``). Non-finite points are left out; fewer than 3 points, or points on
    a line, give no triangles (the points are still returned). Returns ``(points (N', 3), triangles (M, 3))``.
    """
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValidationError(f"Expected points of shape (N, 3), got {P.shape}")
    P = P[np.all(np.isfinite(P), axis=1)]
    none = np.zeros((0, 3), dtype=np.int64)
    if len(P) < 3:
        return P, none
    c = P - P.mean(axis=0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    if s[1] <= 1e-9 * max(s[0], 1e-300):
        return P, none
    from scipy.spatial import Delaunay, QhullError

    try:
        tri = Delaunay(c @ vt[:2].T).simplices
    except QhullError:
        return P, none
    return P, np.asarray(tri, dtype=np.int64)
