"""A map of a room as boxes: a mesh (STL, OBJ, PLY, read with trimesh) or an occupancy grid
(.npy) is turned into voxels, and the occupied voxels are merged greedily into as few
axis-aligned boxes as it finds, which the planner, the guide and the SITL treat as ordinary box
obstacles (one kernel, one packed obstacle array; docs/design.md says why not a distance field).

The merge reproduces the occupied set exactly (the boxes are disjoint and cover every occupied
voxel and nothing else), so a map drawn on the voxel grid (walls, a table, a step whose faces
lie on multiples of the voxel size from the origin) keeps its exact geometry.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..settings_loader import ConfigError

MESH_SUFFIXES = (".stl", ".obj", ".ply")
# the voxel columns are cast a hair off their centres, so no ray runs exactly along a triangle's
# edge (the diagonal of a face on the grid would otherwise be crossed twice or not at all)
RAY_JITTER = (0.5e-6, 0.3e-6)


def map_boxes(file: str, voxel: float, origin=(0.0, 0.0, 0.0), key: str = "map"):
    """[(center, size)] of the boxes the map in file merges into, in world coordinates."""
    path = Path(file)
    if not path.is_file():
        raise ConfigError(f"{key}.file: no such file {path}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        occ, corner = grid_occupancy(np.load(path, allow_pickle=False), voxel, key), np.zeros(3)
    elif suffix in MESH_SUFFIXES:
        occ, corner = mesh_occupancy(load_mesh(path, key), voxel)
    else:
        raise ConfigError(f"{key}.file must be a mesh ({', '.join(MESH_SUFFIXES)}) or an "
                          f"occupancy grid (.npy) (got {path.name})")
    if not occ.any():
        raise ConfigError(f"{key}.file {path.name}: nothing occupied at voxel = {voxel} m")
    base = np.asarray(origin, dtype=float) + corner
    # rounded to a nanometre: 0.3, not 0.30000000000000004, in the logged config
    return [(tuple(round(float(c), 9) for c in base + voxel * (lo + hi) / 2),
             tuple(round(float(s), 9) for s in voxel * (hi - lo))) for lo, hi in merge_boxes(occ)]


def load_mesh(path: Path, key: str = "map"):
    """(triangles (N, 3, 3), outward normals' z (N,)) of a mesh file, through trimesh."""
    try:
        import trimesh
    except ImportError:
        raise ConfigError(f"{key}.file {path.name}: reading a mesh needs trimesh "
                          f"(pip install 'twdrone-mav[maps]')") from None
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:   # trimesh raises many types for a bad file
        raise ConfigError(f"{key}.file {path.name}: not a readable mesh ({exc})") from None
    if len(mesh.faces) == 0:
        raise ConfigError(f"{key}.file {path.name}: the mesh has no faces")
    return np.asarray(mesh.triangles, dtype=float)


def mesh_occupancy(triangles: np.ndarray, voxel: float):
    """(occupancy (nx, ny, nz) bool, the grid's corner) of a closed mesh whose faces turn
    outward; the grid is aligned to multiples of voxel.

    Each column of voxels is a vertical ray through their centres: a face it crosses going up
    enters the solid where the face looks down (winding + 1), leaves it where it looks up (- 1);
    a voxel is occupied where the winding at its centre is positive, so overlapping solids (a
    table top on its legs) count once.
    """
    lo = np.floor(triangles.reshape(-1, 3).min(axis=0) / voxel) * voxel
    n = np.maximum(np.ceil((triangles.reshape(-1, 3).max(axis=0) - lo) / voxel - 1e-9), 1).astype(int)
    winding = np.zeros((n[0], n[1], n[2] + 1))
    for tri in triangles:
        a, b, c = tri
        nz = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(nz) < 1e-15:   # a vertical face: no vertical ray crosses it
            continue
        i0, j0 = np.floor((tri[:, :2].min(axis=0) - lo[:2]) / voxel).astype(int)
        i1, j1 = np.ceil((tri[:, :2].max(axis=0) - lo[:2]) / voxel).astype(int)
        ii, jj = np.meshgrid(np.arange(max(i0, 0), min(i1, n[0])),
                             np.arange(max(j0, 0), min(j1, n[1])), indexing="ij")
        x = lo[0] + (ii + 0.5) * voxel + RAY_JITTER[0] * voxel
        y = lo[1] + (jj + 0.5) * voxel + RAY_JITTER[1] * voxel
        # barycentric coordinates of the column in the triangle's shadow on the ground
        u = ((b[0] - x) * (c[1] - y) - (b[1] - y) * (c[0] - x)) / nz
        v = ((c[0] - x) * (a[1] - y) - (c[1] - y) * (a[0] - x)) / nz
        w = 1.0 - u - v
        hit = (u >= 0) & (v >= 0) & (w >= 0)
        z = u[hit] * a[2] + v[hit] * b[2] + w[hit] * c[2]
        # the first voxel centre above the crossing takes its step of the winding
        k = np.clip(np.ceil((z - lo[2]) / voxel - 0.5), 0, n[2]).astype(int)
        np.add.at(winding, (ii[hit], jj[hit], k), -np.sign(nz))
    return np.cumsum(winding, axis=2)[:, :, :n[2]] > 0.5, lo


def grid_occupancy(grid: np.ndarray, voxel: float, key: str = "map") -> np.ndarray:
    """A 3-D grid (nonzero = occupied, index (i, j, k) the voxel [i, i+1) x [j, j+1) x [k, k+1)
    voxels from the origin), or a 2-D height grid (m above the origin, per cell: a column of
    voxels whose centres lie below it), as a 3-D bool occupancy."""
    if grid.ndim == 3:
        return grid.astype(bool)
    if grid.ndim == 2:
        h = np.asarray(grid, dtype=float)
        if not np.isfinite(h).all():
            raise ConfigError(f"{key}.file: a height grid must be finite")
        nz = max(int(np.ceil(h.max() / voxel)), 1)
        centres = (np.arange(nz) + 0.5) * voxel
        return centres[None, None, :] < h[:, :, None]
    raise ConfigError(f"{key}.file: an occupancy grid must be 3-D (or a 2-D height grid), "
                      f"got {grid.ndim}-D")


def merge_boxes(occ: np.ndarray):
    """[(lo, hi)] index boxes (half-open) that tile the occupied voxels exactly: from the first
    voxel left (in index order) a run along x, grown along y while every row is full, then along
    z while every layer is full; taken away, and again. Disjoint, and a solid block is one box."""
    left = occ.copy()
    flat = left.reshape(-1)
    boxes = []
    start = 0
    while True:
        rest = np.flatnonzero(flat[start:])
        if rest.size == 0:
            return boxes
        start += int(rest[0])
        i, j, k = np.unravel_index(start, left.shape)
        i1 = i + 1
        while i1 < left.shape[0] and left[i1, j, k]:
            i1 += 1
        j1 = j + 1
        while j1 < left.shape[1] and left[i:i1, j1, k].all():
            j1 += 1
        k1 = k + 1
        while k1 < left.shape[2] and left[i:i1, j:j1, k1].all():
            k1 += 1
        left[i:i1, j:j1, k:k1] = False
        boxes.append((np.array([i, j, k]), np.array([i1, j1, k1])))
