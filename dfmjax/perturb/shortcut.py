"""The topological perturbation: two nearby surface regions glued by a tube (genus + 1)."""

from __future__ import annotations

from typing import List, Mapping, Optional, Tuple

import numpy as np
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, connected_components, edge_graph, vertex_normals
from dfmjax.perturb.common import SHORTCUT_RADIUS, SeedLike, _finish, _prepare
from dfmjax.perturb.record import Perturbed
from dfmjax.perturb.surgery import _ball, _cuts_a_disc, _remove_faces, boundary_loops

__all__ = ["add_shortcut"]


def _pivot_distances(graph, n_pivots=32) -> np.ndarray:
    """Edge-graph distances ``(n_pivots, n)`` from farthest-point-sampled pivot vertices."""
    n = graph.shape[0]
    rows = []
    nearest = np.full(n, np.inf)
    p = 0
    for _ in range(min(n_pivots, n)):
        d = csgraph.dijkstra(graph, indices=p)
        rows.append(d)
        nearest = np.minimum(nearest, d)
        finite = np.where(np.isfinite(nearest), nearest, -1.0)
        p = int(np.argmax(finite))
        if finite[p] <= 0:
            break
    return np.asarray(rows)


def _shortcut_candidates(v, f, graph, max_gap, min_geodesic, facing_cos=0.5, n_best=8, separation=0.1,
                         spacing=0.02):
    """Up to ``n_best`` vertex pairs close in space (< ``max_gap``) but far along the
    surface (> ``min_geodesic``) whose normals face each other, closest first, in
    distinct contact regions (endpoints together more than ``separation`` away
    from an earlier pair's).

    Pairs are searched among one vertex per ``spacing``-voxel. "Far along the
    surface" is proved with the triangle-inequality lower bound
    ``max_p |d(p, a) - d(p, b)|`` over farthest-point pivots ``p`` (pairs in
    different components count as far); pairs it cannot prove far are skipped.
    """
    nrm = vertex_normals(v, f, outward=True)
    # One vertex per voxel of side ``spacing`` (the lowest index), so that dense
    # patches do not flood the pair search.
    _, keep = np.unique(np.floor(v / spacing).astype(np.int64), axis=0, return_index=True)
    keep = np.sort(keep)
    pairs = cKDTree(v[keep]).query_pairs(max_gap, output_type="ndarray")
    if len(pairs) == 0:
        return []
    pairs = keep[pairs]
    d = v[pairs[:, 1]] - v[pairs[:, 0]]
    e = np.linalg.norm(d, axis=1)
    ok = ((nrm[pairs[:, 0]] * d).sum(1) > facing_cos * e) & ((nrm[pairs[:, 1]] * -d).sum(1) > facing_cos * e)
    pairs, e = pairs[ok], e[ok]
    if len(pairs) == 0:
        return []
    piv = _pivot_distances(graph)
    with np.errstate(invalid="ignore"):
        gap = np.abs(piv[:, pairs[:, 0]] - piv[:, pairs[:, 1]])
    gap = np.where(np.isnan(gap), np.inf, gap)  # both unreachable from a pivot: no information
    far = np.where(np.isinf(piv[:, pairs[:, 0]]) & np.isinf(piv[:, pairs[:, 1]]), 0.0, gap).max(axis=0) > min_geodesic
    pairs, e = pairs[far], e[far]
    found: List[Tuple[int, int]] = []
    for a, b in pairs[np.argsort(e, kind="stable")].tolist():
        if found:
            fa, fb = v[[x for x, _ in found]], v[[y for _, y in found]]
            da, db = np.linalg.norm(fa - v[a], axis=1), np.linalg.norm(fb - v[b], axis=1)
            ea, eb = np.linalg.norm(fb - v[a], axis=1), np.linalg.norm(fa - v[b], axis=1)
            if np.any(np.minimum(da + db, ea + eb) < separation):  # same contact region
                continue
        found.append((a, b))
        if len(found) == n_best:
            break
    return found


def _loop_area(points, axis):
    """Signed area of a closed polygon ``(l, 3)`` about unit ``axis``."""
    c = points - points.mean(0)
    return 0.5 * float(np.cross(c, np.roll(c, -1, axis=0)).sum(0) @ axis)


def _zipper(loop_a, loop_b, v, axis):
    """Triangles bridging boundary loop A with loop B (both in face orientation).

    A is walked forwards and B backwards (so both turn the same way about
    ``axis``, the direction from A's centre to B's), starting from the B vertex
    at the angle nearest to A's first vertex and merging the two loops by
    arc-length fraction, so the strip never twists. Each triangle uses a rim
    edge in the direction opposite to its face's, so orientation stays consistent.
    """
    bb = loop_b[::-1]
    u = np.cross(axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 0.5:
        u = np.cross(axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)

    def angle(points, centre):
        d = points - centre
        return np.arctan2(d @ w, d @ u)

    a0 = angle(v[loop_a[:1]], v[loop_a].mean(0))[0]
    diff = np.angle(np.exp(1j * (angle(v[bb], v[bb].mean(0)) - a0)))
    bb = np.roll(bb, -int(np.argmin(np.abs(diff))))

    def fractions(loop):
        seg = np.linalg.norm(v[np.roll(loop, -1)] - v[loop], axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()  # (l + 1,), ends at 1

    ta, tb = fractions(loop_a), fractions(bb)
    p, q = len(loop_a), len(bb)
    i = j = 0
    tris = []
    while i < p or j < q:
        if j >= q or (i < p and ta[i + 1] <= tb[j + 1]):
            tris.append((loop_a[(i + 1) % p], loop_a[i], bb[j % q]))
            i += 1
        else:
            tris.append((bb[j], bb[(j + 1) % q], loop_a[i % p]))
            j += 1
    return np.asarray(tris, dtype=np.int64)


def add_shortcut(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
                 radius: Optional[float] = None, max_gap: float = 0.15, min_geodesic: float = 0.35) -> Perturbed:
    """Glue two nearby surface regions with a tube (a topological shortcut, genus + 1).

    Finds two vertices closer than ``max_gap`` in space but farther than
    ``min_geodesic`` along the surface, whose normals face each other (e.g. a
    hand near a thigh), removes a geodesic disc of radius
    ``SHORTCUT_RADIUS[level - 1]`` around each (unit-area scale) and bridges the
    two rims with one strip of triangles (orientation kept, so the mesh stays an
    oriented manifold). The Euler characteristic drops by 2; no vertex is added,
    landmarks in the discs are dropped. Candidate pairs come from distinct
    contact regions; the pair is drawn (seeded) among the three closest regions
    and is the same at every level (it must glue at every level's radius), so
    levels differ only by the size of the glued discs. ``params["pair"]``,
    ``params["gap_unit"]`` record where and how wide the bridge is.

    The tube is straight and is not checked against intersecting other parts
    of the surface (the facing-normals rule makes that unlikely).

    Raises:
      DfmError: no such pair of regions (e.g. a convex shape), or the cut discs
        do not leave exactly two simple facing rims.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    r = SHORTCUT_RADIUS[level - 1] if radius is None else float(radius)
    r_max = max(SHORTCUT_RADIUS[-1], r)
    radii = sorted(set(SHORTCUT_RADIUS) | {r})
    graph = edge_graph(v, f)
    n_comp = connected_components(mesh)
    candidates = _shortcut_candidates(v, f, graph, max_gap, min_geodesic)
    if not candidates:
        raise DfmError(
            f"topology on {mesh.name}: no two surface regions closer than {max_gap} (unit-area scale) "
            f"that are more than {min_geodesic} apart along the surface"
        )
    reasons = []
    # The same pair at every level: the first one that works at every level's radius, trying
    # the three closest regions in a seeded random order, then the others from the closest.
    head = min(3, len(candidates))
    for k in np.concatenate([rng.permutation(head), np.arange(head, len(candidates))]):
        a, b = candidates[k]
        try:
            for c in (a, b):
                if not _cuts_a_disc(v, f, _ball(graph, c, r_max)):
                    raise DfmError(f"the {r_max:.3g}-disc around vertex {c} is not a topological disc")
            for rr in radii[::-1]:
                glued = _glue(v, f, graph, a, b, rr, n_comp)
                if rr == r:
                    result = glued
            break
        except DfmError as e:
            reasons.append(f"pair {a}-{b}: {e}")
    else:
        raise DfmError(f"topology on {mesh.name}: none of {len(candidates)} candidate pairs could be glued "
                       f"(first reason: {reasons[0]})")
    vc, fn, old, n_tube = result
    return _finish("topology", level, mesh, frame, v, f, vc, fn, old, lms, None,
                   {"pair": np.asarray([a, b]), "gap_unit": float(np.linalg.norm(v[a] - v[b])),
                    "radius_unit": r, "tube_faces": n_tube, "rejected_pairs": len(reasons)})


def _glue(v, f, graph, a, b, r, n_comp):
    """Cut the ``r``-discs around ``a`` and ``b`` and bridge their rims; (v, f, old, n_tube)."""
    gone = _ball(graph, a, r) | _ball(graph, b, r)
    before = {frozenset(l.tolist()) for l in boundary_loops(Mesh(v, f))}
    vc, fc, old = _remove_faces(v, f, gone[f].any(axis=1), n_comp)
    loops = [l for l in boundary_loops(Mesh(vc, fc)) if frozenset(old[l].tolist()) not in before]
    if len(loops) != 2:
        raise DfmError(f"the two cut discs left {len(loops)} new rims, not 2")
    la, lb = loops
    if np.linalg.norm(vc[la].mean(0) - v[a]) > np.linalg.norm(vc[lb].mean(0) - v[a]):
        la, lb = lb, la
    axis = vc[lb].mean(0) - vc[la].mean(0)
    axis /= max(np.linalg.norm(axis), 1e-30)
    if _loop_area(vc[la], axis) * _loop_area(vc[lb][::-1], axis) <= 0:
        raise DfmError("the two rims do not face each other")
    tube = _zipper(la, lb, vc, axis)
    return vc, np.concatenate([fc, tube]), old, len(tube)
