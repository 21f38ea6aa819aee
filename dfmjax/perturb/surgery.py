"""Mesh surgery for the perturbations that cut: boundaries, the Euler characteristic,
geodesic balls, whether a cut region is a disc, and removing faces cleanly."""

from __future__ import annotations

from typing import Dict, List

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, connected_components, unique_edges

__all__ = ["boundary_edges", "boundary_loops", "euler_characteristic"]


def boundary_edges(mesh: Mesh) -> np.ndarray:
    """Edges used by exactly one face, ``(b, 2) int64``, oriented as in that face.

    Hole rims are boundary edges; a closed mesh has none. Useful for plotting
    hole boundaries (``mesh.vertices[boundary_edges(mesh)]`` is ``(b, 2, 3)``).
    """
    f = np.asarray(mesh.faces, dtype=np.int64)
    if len(f) == 0:
        return np.zeros((0, 2), np.int64)
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(half, axis=1)
    base = int(f.max()) + 1
    _, inv, counts = np.unique(key[:, 0] * base + key[:, 1], return_inverse=True, return_counts=True)
    return half[counts[inv.ravel()] == 1]


def boundary_loops(mesh: Mesh) -> List[np.ndarray]:
    """Boundary loops, each an ``(l,) int64`` vertex cycle following the faces' orientation.

    Raises:
      DfmError: if a vertex starts two boundary edges (a bow-tie) or the mesh is
        not consistently oriented along its boundary.
    """
    be = boundary_edges(mesh)
    if len(be) == 0:
        return []
    nxt: Dict[int, int] = {}
    for u, v in be.tolist():
        if u in nxt:
            raise DfmError(f"{mesh.name}: vertex {u} starts two boundary edges (non-manifold vertex)")
        nxt[u] = v
    loops = []
    seen = set()
    for start in nxt:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = nxt[start]
        while cur != start:
            if cur in seen or cur not in nxt:
                raise DfmError(f"{mesh.name}: boundary is not a set of simple consistently oriented loops")
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def euler_characteristic(mesh: Mesh) -> int:
    """V - E + F (2 for a sphere; each handle subtracts 2, each hole 1)."""
    edges, _ = unique_edges(np.asarray(mesh.faces))
    return int(mesh.n_vertices - len(edges) + mesh.n_faces)


def _remove_faces(v, f, drop, n_components: int):
    """Drop faces, then bow-tie vertices and cut-off pieces; compact.

    Returns (v_new, f_new, old_index (n_new,)).
    """
    n = len(v)
    f = f[~drop]
    for _ in range(1000):
        if len(f) == 0:
            raise DfmError("removing the faces left an empty mesh")
        be = boundary_edges(Mesh(v, f))
        deg = np.bincount(be.ravel(), minlength=n)
        bow = deg > 2
        if not bow.any():
            break
        f = f[~bow[f].any(axis=1)]
    else:  # pragma: no cover - removal is finite
        raise DfmError("could not remove non-manifold vertices")
    # Keep the largest n_components components (by face count).
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    g = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, lab = csgraph.connected_components(g, directed=False)
    flab = lab[f[:, 0]]
    ids, sizes = np.unique(flab, return_counts=True)
    keep_ids = ids[np.argsort(-sizes, kind="stable")[:n_components]]
    f = f[np.isin(flab, keep_ids)]
    used = np.zeros(n, dtype=bool)
    used[f.ravel()] = True
    old = np.flatnonzero(used)
    new_of_old = np.full(n, -1, dtype=np.int64)
    new_of_old[old] = np.arange(len(old))
    return v[old], new_of_old[f], old


def _ball(graph, centre, radius) -> np.ndarray:
    """``(n,) bool``: vertices closer than ``radius`` to ``centre`` along mesh edges."""
    return csgraph.dijkstra(graph, indices=int(centre), limit=radius) < radius


def _cuts_a_disc(v, f, gone) -> bool:
    """Whether removing the faces around vertices ``gone`` opens exactly one new simple
    rim and splits no component (the removed region is a topological disc)."""
    n_loops = len(boundary_loops(Mesh(v, f))) if len(boundary_edges(Mesh(v, f))) else 0
    rest = f[~gone[f].any(axis=1)]
    if len(rest) == 0:
        return False
    cut = Mesh(v, rest)
    be = boundary_edges(cut)
    if np.bincount(be.ravel(), minlength=len(v)).max() > 2:  # bow-tie vertex
        return False
    try:
        loops = boundary_loops(cut)
    except DfmError:
        return False
    used = np.zeros(len(v), dtype=bool)
    used[rest.ravel()] = True
    comp_before = connected_components(Mesh(v, f))
    rows = np.concatenate([rest[:, 0], rest[:, 1], rest[:, 2]])
    cols = np.concatenate([rest[:, 1], rest[:, 2], rest[:, 0]])
    g = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(v), len(v)))
    n_comp = csgraph.connected_components(g, directed=False)[0] - int((~used).sum())
    return len(loops) == n_loops + 1 and n_comp == comp_before
