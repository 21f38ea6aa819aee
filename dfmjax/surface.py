"""Nearest points on a triangle mesh's surface, and the distance between two surfaces.

Exact (not vertex-to-vertex) closest points: :func:`closest_on_surface` returns,
for query points, the nearest point of any triangle, its distance and its face;
:func:`surface_deviation` is the mean two-sided (Chamfer) distance between two
surfaces built on it. numpy/scipy, not differentiated; used to carry landmarks
and measure distortion in :mod:`dfmjax.perturb` and to keep re-sampled vertices
on the input surface in :mod:`dfmjax.remesh`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from dfmjax.mesh import Mesh, face_areas, vertex_areas

__all__ = ["closest_on_surface", "closest_points", "nearest_corner", "surface_samples", "deviation",
           "surface_deviation", "farthest_point_sample"]


def _vertex_face_table(n: int, f: np.ndarray) -> np.ndarray:
    """``(n, max_valence)`` face ids around each vertex, padded with -1."""
    vid = f.ravel()
    fid = np.repeat(np.arange(len(f)), 3)
    order = np.argsort(vid, kind="stable")
    vid, fid = vid[order], fid[order]
    counts = np.bincount(vid, minlength=n)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(vid)) - start[vid]
    table = np.full((n, max(int(counts.max()), 1)), -1, dtype=np.int64)
    table[vid, slot] = fid
    return table


def _closest_on_triangles(p, a, b, c):
    """Closest point to ``p`` on triangles ``(a, b, c)``, all ``(k, 3)`` (Voronoi regions)."""

    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)

    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in = np.where(denom != 0, vb / denom, 0.0)
        w_in = np.where(denom != 0, vc / denom, 0.0)
        out = a + ab * v_in[:, None] + ac * w_in[:, None]
        done = np.zeros(len(p), dtype=bool)

        def put(mask, value):
            nonlocal done
            m = mask & ~done
            out[m] = value[m]
            done |= m

        put((d1 <= 0) & (d2 <= 0), a)
        put((d3 >= 0) & (d4 <= d3), b)
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t[:, None])
        put((d6 >= 0) & (d5 <= d6), c)
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t[:, None])
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + (c - b) * t[:, None])
    return out


def closest_on_surface(v, f, q, chunk: int = 8192):
    """Exact nearest surface points of ``(v, f)`` to queries ``q``: (dist (Q,), point (Q,3), face (Q,)).

    A first answer from the triangles around the nearest vertex bounds the
    distance by ``U``; another triangle can only beat it if its centroid is
    within ``U + rho`` (``rho``: its radius about its centroid). Those come from
    nearest-centroid queries (ball queries where more may exist), in tiers of
    triangle size so that a few huge triangles (spikes) do not inflate every query.
    """
    q = np.asarray(q, dtype=np.float64)
    cen = v[f].mean(axis=1)
    rho = np.linalg.norm(v[f] - cen[:, None, :], axis=2).max(axis=1)
    # Tiers of triangles by size (each at most twice its smallest), so that the
    # search radius of each tier is set by its own largest triangle.
    edges = float(np.median(rho)) * 1.5 * 2.0 ** np.arange(0, 60)
    tier_of = np.searchsorted(edges, rho)
    tiers = []
    for t in np.unique(tier_of):
        sel = np.flatnonzero(tier_of == t)
        tiers.append((sel, cKDTree(cen[sel]), float(rho[sel].max())))
    table = _vertex_face_table(len(v), f)
    _, nearest_vertex = cKDTree(v).query(q)
    tiny = 1e-12 * max(float(np.ptp(v, axis=0).max()), 1e-300)
    dist = np.empty(len(q))
    point = np.empty((len(q), 3))
    face = np.empty(len(q), dtype=np.int64)
    for s in range(0, len(q), chunk):
        qq = q[s : s + chunk]
        ring = table[nearest_vertex[s : s + chunk]]
        rows = [np.repeat(np.arange(len(qq)), ring.shape[1])[ring.ravel() >= 0]]
        fids = [ring.ravel()[ring.ravel() >= 0]]
        tri = f[fids[0]]
        cp = _closest_on_triangles(qq[rows[0]], v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
        bound = np.full(len(qq), np.inf)
        np.minimum.at(bound, rows[0], np.linalg.norm(cp - qq[rows[0]], axis=1))
        # Queries already on the surface (distance 0 to a face around their nearest
        # vertex, e.g. unchanged parts of a cut mesh) need no further search.
        need = np.flatnonzero(bound > tiny)
        bound = bound * (1 + 1e-9) + tiny
        for sel, tree, rmax in tiers:
            if len(need) == 0:
                break
            k = min(32, len(sel))
            dk, ik = tree.query(qq[need], k=k, distance_upper_bound=float(bound[need].max() + rmax))
            dk, ik = dk.reshape(len(need), k), ik.reshape(len(need), k)
            found = ik < len(sel)
            r = np.repeat(need, k)[found.ravel()]
            fi = sel[ik[found]]
            more = need[dk[:, -1] <= bound[need] + rmax] if k < len(sel) else np.zeros(0, np.int64)
            if len(more):
                hits = tree.query_ball_point(qq[more], bound[more] + rmax, return_sorted=False)
                lens = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
                r = np.concatenate([r, np.repeat(more, lens)])
                fi = np.concatenate([fi, sel[np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])]])
            keep = np.linalg.norm(cen[fi] - qq[r], axis=1) <= bound[r] + rho[fi]
            rows.append(r[keep])
            fids.append(fi[keep])
        rows, fids = np.concatenate(rows), np.concatenate(fids)
        tri = f[fids]
        cp = _closest_on_triangles(qq[rows], v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
        d = np.linalg.norm(cp - qq[rows], axis=1)
        order = np.lexsort((d, rows))  # by query, then distance
        first = order[np.r_[True, rows[order][1:] != rows[order][:-1]]]
        dist[s + rows[first]] = d[first]
        point[s + rows[first]] = cp[first]
        face[s + rows[first]] = fids[first]
    return dist, point, face


def closest_points(mesh: Mesh, points: np.ndarray):
    """Nearest points on ``mesh``'s surface to ``points`` ``(Q, 3)``.

    Returns:
      ``(dist (Q,) float64, nearest (Q, 3) float64, face (Q,) int64)``.
    """
    return closest_on_surface(mesh.vertices, mesh.faces, points)


def nearest_corner(v, f, points, face):
    """For points lying on faces ``face``, the nearest of the face's three vertices."""
    tri = f[face]
    d = np.linalg.norm(v[tri] - points[:, None, :], axis=2)
    return tri[np.arange(len(face)), np.argmin(d, axis=1)]


def surface_samples(v, f):
    """Area-weighted sample points of a surface: vertices and face centroids, weights sum to 1."""
    fa = face_areas(v, f)
    va = vertex_areas(v, f)
    pts = np.concatenate([v, v[f].mean(axis=1)])
    w = np.concatenate([va, fa])
    return pts, w / w.sum()


def deviation(va, fa, vb, fb) -> float:
    """:func:`surface_deviation` of two surfaces given as vertex and face arrays."""
    pa, wa = surface_samples(va, fa)
    pb, wb = surface_samples(vb, fb)
    dab, _, _ = closest_on_surface(vb, fb, pa)
    dba, _, _ = closest_on_surface(va, fa, pb)
    return float(0.5 * (np.sum(wa * dab) + np.sum(wb * dba)))


def surface_deviation(a: Mesh, b: Mesh) -> float:
    """Mean two-sided surface distance (a Chamfer distance) between ``a`` and ``b``, in their units.

    ``(E_a[d(x, b)] + E_b[d(y, a)]) / 2``: expectations area-weighted over each
    mesh's vertices and face centroids, ``d`` the exact distance to the nearest
    point of the other surface. (The mean, not the RMS: a few outlying points,
    e.g. a collapsed ear tip, must not dominate it.)
    """
    return deviation(a.vertices, a.faces, b.vertices, b.faces)


def farthest_point_sample(points: np.ndarray, n_samples: int, start: int = 0) -> np.ndarray:
    """Greedy farthest-point sampling: ``(n_samples,) int64`` indices into ``points (n, 3)``.

    Deterministic (starts at vertex ``start``); euclidean distances, ``O(n * n_samples)``
    work and ``O(n)`` memory. All indices when ``n_samples >= n``.
    """
    pts = np.asarray(points, np.float64)
    n = len(pts)
    if n_samples >= n:
        return np.arange(n, dtype=np.int64)
    idx = np.empty(int(n_samples), np.int64)
    idx[0] = int(start)
    d = np.sum((pts - pts[idx[0]]) ** 2, axis=1)
    for i in range(1, int(n_samples)):  # one vectorised distance update per sample
        idx[i] = int(np.argmax(d))
        np.minimum(d, np.sum((pts - pts[idx[i]]) ** 2, axis=1), out=d)
    return idx
