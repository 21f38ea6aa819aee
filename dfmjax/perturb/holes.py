"""Perturbations that cut: a few geodesic holes, and many one-vertex micro-holes.
Landmarks on removed vertices are dropped, never guessed."""

from __future__ import annotations

from typing import Mapping, Optional

import numpy as np
from scipy.sparse import csgraph

from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, connected_components, edge_graph, mean_edge_length
from dfmjax.perturb.common import HOLE_RADIUS, MICRO_FRACTION, SeedLike, _finish, _prepare
from dfmjax.perturb.record import Perturbed
from dfmjax.perturb.surgery import _ball, _cuts_a_disc, _remove_faces

__all__ = ["cut_holes", "cut_micro_holes"]


def _spread_centres(v, f, graph, rng, count, min_dist, radius):
    """Up to ``count`` random vertices, pairwise farther apart than ``min_dist``, whose
    ``radius`` ball is a disc (level-independent: ``radius`` is the largest level's)."""
    chosen = []
    for i in rng.permutation(len(v)):
        apart = all(np.linalg.norm(v[i] - v[j]) > min_dist for j in chosen)
        if apart and _cuts_a_disc(v, f, _ball(graph, i, radius)):
            chosen.append(int(i))
            if len(chosen) == count:
                break
    return np.asarray(chosen, dtype=np.int64)


def cut_holes(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
              n_holes: int = 3, radius: Optional[float] = None) -> Perturbed:
    """Remove every vertex within geodesic (edge-graph) distance ``radius`` of a few centres.

    ``n_holes`` centres are drawn pairwise more than ``2 * (HOLE_RADIUS[-1] + 2
    edges)`` apart (fewer if no more fit: ``params["centres"]``), each where a
    ball of the largest level's radius is a topological disc (so a hole never
    cuts a limb off or wraps around a thin part), the same centres at every
    level; ``radius = HOLE_RADIUS[level - 1]`` on the
    unit-area scale. The faces around removed vertices go; landmarks on
    removed vertices are dropped.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    r = HOLE_RADIUS[level - 1] if radius is None else float(radius)
    r_max = max(HOLE_RADIUS[-1], r)
    graph = edge_graph(v, f)
    # Rims lie within r + one edge of their centre: keep the holes' rims apart.
    min_dist = 2.0 * (r_max + 2.0 * mean_edge_length(v, f))
    centres = _spread_centres(v, f, graph, rng, int(n_holes), min_dist, r_max)
    if len(centres) == 0:
        raise DfmError(f"holes on {mesh.name}: no vertex whose {r_max:.3g}-ball is a disc")
    d = csgraph.dijkstra(graph, indices=centres, limit=r, min_only=True)
    gone = d < r
    vn, fn, old = _remove_faces(v, f, gone[f].any(axis=1), connected_components(mesh))
    return _finish("holes", level, mesh, frame, v, f, vn, fn, old, lms, None,
                   {"centres": centres, "radius_unit": r})


def cut_micro_holes(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
                    fraction: Optional[float] = None) -> Perturbed:
    """Many one-vertex holes: ``round(fraction * n)`` vertices removed with their faces.

    Removed vertices are at least 3 edges apart (no two holes share a rim
    vertex), drawn greedily in a seeded random order (the first ones at every
    level). ``fraction = MICRO_FRACTION[level - 1]``; fewer holes are cut if the
    mesh has no room for more (``params["count"]`` says how many).
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    n = len(v)
    a = edge_graph(v, f, weighted=False)
    ring2 = ((a + a @ a) > 0).tocsr()
    frac = MICRO_FRACTION[level - 1] if fraction is None else float(fraction)
    want = int(np.clip(round(frac * n), 1, n))
    locked = np.zeros(n, dtype=bool)
    chosen = []
    for i in rng.permutation(n):
        if locked[i]:
            continue
        chosen.append(int(i))
        locked[i] = True
        locked[ring2.indices[ring2.indptr[i] : ring2.indptr[i + 1]]] = True
        if len(chosen) == want:
            break
    gone = np.zeros(n, dtype=bool)
    gone[chosen] = True
    vn, fn, old = _remove_faces(v, f, gone[f].any(axis=1), connected_components(mesh))
    return _finish("micro_holes", level, mesh, frame, v, f, vn, fn, old, lms, None,
                   {"removed": np.asarray(chosen), "count": len(chosen)})
