"""Partial shapes: telling the user, cutting shapes for measurement, and a partial-aware refinement.

The network and the refinement assume two complete shapes (a map between closed surfaces of
about the same area). A shape with a hand cut off, a scan with holes or a single view is
matched all the same, and its maps are worse where the shapes differ; so
:meth:`dfmjax.inference.Matcher.match` warns (:class:`PartialShapeWarning`, also printed by
``dfmjax-match``) when a shape

* has an **open boundary** (edges used by a single face, :func:`dfmjax.mesh.unique_edges`):
  the warning gives the number of boundary loops and their length relative to the square
  root of the shape's area; or
* has **much less area than its partner**: below :data:`AREA_RATIO` of it, in the units the
  shapes come in (FAUST_r's complete humans differ by up to 1.9x in area, so a small cut is
  told by its boundary, not by its area). A point cloud's area is its robust Laplacian's
  mass; a point cloud has no boundary edges to count.

For measurement, :func:`cut_ball` cuts a region (every face within a geodesic ball around a
vertex, the radius chosen so that a given share of the area goes) and returns the kept
vertices' old indices, so that ground truth on the full shape still applies
(:func:`restrict_ground_truth`).

The partial-aware refinement (:func:`refine_partial`) is the rectangular ZoomOut of partial
functional maps: where a part ``P`` of area ``r`` times its full partner's, the first
``k`` eigenfunctions of ``P`` correspond to about the first ``k / r`` of the full shape
(Weyl's law: eigenvalues grow as ``4 pi i / area``), so the map between them is a
``(r K) x K`` slanted block and not the square ``K x K`` the default refinement fits. It refits
the direct and symmetric maps of a pair at those sizes, from the default path's maps, with
the network's feature guides. Measured on cut FAUST_r shapes: ``benchmarks/results/partial.md``.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from dfmjax.mesh import Mesh, edge_graph, face_areas, total_area, unique_edges
from dfmjax.perturb.surgery import _remove_faces
from dfmjax.point_cloud import is_point_cloud, point_cloud_area

__all__ = [
    "AREA_RATIO",
    "PartialShapeWarning",
    "ShapeExtent",
    "shape_extent",
    "partial_messages",
    "warn_if_partial",
    "cut_ball",
    "restrict_ground_truth",
    "slanted_zoomout",
    "area_ratio_from_map",
    "refine_partial",
]

#: a shape with less than this share of its partner's area is reported as partial
AREA_RATIO = 0.5


class PartialShapeWarning(UserWarning):
    """A shape to be matched looks partial: an open boundary, or much less area than its partner."""


@dataclasses.dataclass(frozen=True)
class ShapeExtent:
    """What tells a partial shape: its area (in its own units), boundary edges, loops and length."""

    name: str
    area: float
    boundary_edges: int
    boundary_loops: int
    boundary_length: float
    point_cloud: bool = False

    @property
    def closed(self) -> bool:
        return self.boundary_edges == 0


def shape_extent(shape: Mesh) -> ShapeExtent:
    """:class:`ShapeExtent` of a mesh, or of a point cloud (area from its robust Laplacian, no boundary)."""
    if is_point_cloud(shape):
        return ShapeExtent(shape.name, point_cloud_area(shape), 0, 0, 0.0, point_cloud=True)
    edges, counts = unique_edges(shape.faces)
    be = edges[counts == 1]
    loops = 0
    length = 0.0
    if len(be):
        v = shape.vertices
        length = float(np.linalg.norm(v[be[:, 0]] - v[be[:, 1]], axis=1).sum())
        used = np.unique(be)
        g = sp.coo_matrix((np.ones(len(be)), (be[:, 0], be[:, 1])), shape=(shape.n_vertices,) * 2)
        loops = int(csgraph.connected_components(g, directed=False)[0] - (shape.n_vertices - len(used)))
    return ShapeExtent(shape.name, total_area(shape), int(len(be)), loops, length)


def partial_messages(a: Mesh, b: Mesh, area_ratio: float = AREA_RATIO) -> List[str]:
    """One line per shape of the pair that looks partial (empty when both look complete)."""
    ea, eb = shape_extent(a), shape_extent(b)
    out = []
    for e, other in ((ea, eb), (eb, ea)):
        why = []
        if not e.closed:
            why.append(f"an open boundary ({e.boundary_loops} loop{'s' if e.boundary_loops != 1 else ''}, "
                       f"{e.boundary_edges} edges, total length {e.boundary_length / np.sqrt(e.area):.2f} x "
                       "sqrt(its area))")
        share = e.area / other.area if other.area > 0 else 1.0
        if share < area_ratio:
            why.append(f"{100 * share:.0f}% of the area of {other.name} (if both are in the same units)")
        if why:
            out.append(f"{e.name} looks partial: {' and '.join(why)}; its area is {100 * share:.0f}% of "
                       f"{other.name}'s. The maps are meant for complete shapes: expect larger errors near "
                       "the missing part, and points of the other shape that have no counterpart are sent "
                       "somewhere all the same (docs/partial_and_point_clouds.md)")
    return out


def warn_if_partial(a: Mesh, b: Mesh, area_ratio: float = AREA_RATIO, stacklevel: int = 3) -> List[str]:
    """:func:`partial_messages`, each issued as a :class:`PartialShapeWarning`; returns them."""
    msgs = partial_messages(a, b, area_ratio)
    for m in msgs:
        warnings.warn(m, PartialShapeWarning, stacklevel=stacklevel)
    return msgs


# ----------------------------------------------------------------------------- cutting


def cut_ball(mesh: Mesh, centre: int, area_fraction: float, name: Optional[str] = None) -> Tuple[Mesh, np.ndarray]:
    """Remove every face within a geodesic (edge-graph) ball around vertex ``centre``, the radius
    chosen so that about ``area_fraction`` of the area goes (a hand, a forearm, an arm as it
    grows); pieces cut off and bow-tie vertices go too (the largest component is kept).

    Returns ``(cut mesh, kept)``: ``kept (n_new,) int64`` is the old index of every new vertex
    (so a landmark at old vertex ``i`` is at ``searchsorted(kept, i)`` when ``i`` is kept)."""
    v, f = mesh.vertices, mesh.faces
    d = csgraph.dijkstra(edge_graph(v, f), indices=int(centre))
    fd = d[f].max(axis=1)  # a face goes when all its vertices are inside the ball
    order = np.argsort(fd)
    share = np.cumsum(face_areas(v, f)[order]) / total_area(mesh)
    m = int(np.searchsorted(share, float(area_fraction)))
    drop = np.zeros(len(f), bool)
    drop[order[: m + 1]] = True
    vn, fn, kept = _remove_faces(v, f, drop, 1)
    return Mesh(vn, fn, name or f"{mesh.name}_cut{round(100 * area_fraction)}"), np.asarray(kept, np.int64)


def restrict_ground_truth(gt, kept_src: Optional[np.ndarray] = None, kept_tgt: Optional[np.ndarray] = None):
    """A :class:`~dfmjax.metrics.GroundTruth` on cut shapes: landmark pairs whose vertices were
    kept on both sides, re-indexed into the cut shapes (``kept_*``: :func:`cut_ball`'s index maps;
    ``None``: that side was not cut)."""
    src, tgt = np.asarray(gt.src, np.int64), np.asarray(gt.tgt, np.int64)
    ok = np.ones(len(src), bool)
    for side, kept in ((0, kept_src), (1, kept_tgt)):
        if kept is None:
            continue
        idx = src if side == 0 else tgt
        pos = np.clip(np.searchsorted(kept, idx), 0, len(kept) - 1)
        ok &= kept[pos] == idx
        if side == 0:
            src = pos
        else:
            tgt = pos
    return dataclasses.replace(gt, src=src[ok], tgt=tgt[ok])


# ----------------------------------------------------------------------------- partial-aware refinement


def _nearest(x: np.ndarray, y: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """For every row of ``x``, the index of its nearest row of ``y`` (euclidean, float32 BLAS)."""
    x, y = np.asarray(x, np.float32), np.asarray(y, np.float32)
    yy = np.einsum("ij,ij->i", y, y)
    out = np.empty(len(x), np.int64)
    for s in range(0, len(x), chunk):
        out[s:s + chunk] = np.argmin(yy[None, :] - 2.0 * x[s:s + chunk] @ y.T, axis=1)
    return out


def slanted_zoomout(p2p_xy: np.ndarray, evecs_x: np.ndarray, evecs_y: np.ndarray, mass_x: np.ndarray,
                    ratio: float, k_start: int = 30, k_end: int = 100, step: int = 5,
                    guide_x: Optional[np.ndarray] = None, guide_y: Optional[np.ndarray] = None) -> np.ndarray:
    """ZoomOut with rectangular maps for a pair of unequal extent: the point map x -> y refined.

    ``ratio``: area of x over area of y in common units (below 1: x is a part of y; above 1: y
    is a part of x). The larger shape's basis grows ``k_start, k_start + step, ..., k_end``, the
    smaller one's is ``min(ratio, 1/ratio)`` times as large, and every iteration refits
    ``C_yx = Phi_x^T M_x Phi_y[p2p]`` at those sizes and reads the point map off it (nearest
    neighbours of ``Phi_x`` among ``Phi_y C^T``, beside the guides when given). Square maps
    (plain ZoomOut) at ``ratio = 1``.

    Returns ``(n_x,) int64`` indices into y.
    """
    p2p = np.asarray(p2p_xy, np.int64)
    ex, ey = np.asarray(evecs_x, np.float64), np.asarray(evecs_y, np.float64)
    mx = np.asarray(mass_x, np.float64)
    r = float(ratio)
    k_end = int(min(k_end, ex.shape[1] if r >= 1 else ey.shape[1]) if r != 1 else min(k_end, ex.shape[1], ey.shape[1]))
    ks = list(range(int(k_start), k_end, int(step))) + [k_end]
    for K in ks:
        small = max(1, int(round(min(r, 1 / r) * K)))
        kx, ky = (small, K) if r < 1 else (K, small)
        kx, ky = min(kx, ex.shape[1]), min(ky, ey.shape[1])
        C = ex[:, :kx].T @ (mx[:, None] * ey[p2p, :ky])  # (kx, ky): functions on y -> on x
        emb_y, emb_x = ey[:, :ky] @ C.T, ex[:, :kx]
        if guide_x is not None:
            emb_x, emb_y = np.hstack([emb_x, guide_x]), np.hstack([emb_y, guide_y])
        p2p = _nearest(emb_x, emb_y)
    return p2p


def area_ratio_from_map(p2p_xy: np.ndarray, xyz_x: np.ndarray, xyz_y: np.ndarray, k: int = 24) -> float:
    """Estimated area of x over area of y in common units, from a point map x -> y between the two
    shapes each scaled to unit area (scale-free: the shapes may come in any units).

    A part of area ``r`` times its whole, scaled to unit area, is ``1 / sqrt(r)`` times larger
    than the whole so scaled; so the median ratio ``s`` of distances between nearby points of x
    (each point and its ``k`` nearest neighbours) to those of their images on y estimates
    ``sqrt(r)`` and the result is ``s^2`` (1 for two complete near-isometric shapes)."""
    from scipy.spatial import cKDTree

    x, y = np.asarray(xyz_x, np.float64), np.asarray(xyz_y, np.float64)
    p = np.asarray(p2p_xy, np.int64)
    k = int(min(k, len(x) - 1))
    d, idx = cKDTree(x).query(x, k=k + 1)
    dx = d[:, 1:].ravel()
    dy = np.linalg.norm(y[p[np.repeat(np.arange(len(x)), k)]] - y[p[idx[:, 1:].ravel()]], axis=1)
    keep = dx > 0
    return float(np.median(dy[keep] / dx[keep]) ** 2)


def refine_partial(matcher, a, b, result, ratio: Optional[float] = None, which: Sequence[str] = ("direct_ab", "direct_ba",
                   "symmetric_ab", "symmetric_ba"), start: str = "refined", k_start: int = 30,
                   guided: bool = True) -> Dict[str, np.ndarray]:
    """The partial-aware maps of a matched pair: :func:`slanted_zoomout` of each map in ``which``.

    Args:
      matcher: the :class:`~dfmjax.inference.Matcher` that matched the pair.
      a, b: the pair's :class:`~dfmjax.inference.PreparedShape` s.
      result: its :class:`~dfmjax.inference.MatchResult`.
      ratio: area of a over area of b in common units; ``None``: estimated from the default
        path's direct map a -> b (:func:`area_ratio_from_map`; the shapes may come in any units).
      start: ``"refined"`` (from the default path's maps) or ``"raw"`` (the network's).
      guided: with the network's per-vertex features as guides (the default path's weight).
    """
    src = result.refined if start == "refined" and result.refined else result.raw
    if ratio is None:
        ratio = area_ratio_from_map((result.refined or result.raw)["direct_ab"], a.record["xyz"][: a.n],
                                    b.record["xyz"][: b.n])
    shapes = {"a": a, "b": b}
    feats = {}
    w = float(matcher.refinement.feature_weight) if guided else 0.0
    if w:
        from dfmjax.refine import feature_guides

        for key, s in shapes.items():
            f = matcher.vertex_features(s)
            feats[key] = np.asarray(feature_guides(f, s.mass, s.mask, w, matcher.k_refine))[: s.n]
    out = {}
    for name in which:
        kind, x, y = name.split("_")[0], name[-2], name[-1]
        sx, sy = shapes[x], shapes[y]
        gx = gy = None
        if w:
            gx, gy = feats[x], feats[y]
            if kind != "direct":  # the target's halves swapped, as in dfmjax.refine
                half = gy.shape[1] // 2
                gy = np.hstack([gy[:, half:], gy[:, :half]])
        r = ratio if x == "a" else 1.0 / ratio
        out[name] = slanted_zoomout(src[name], sx.evecs[: sx.n], sy.evecs[: sy.n], sx.mass[: sx.n], r,
                                    k_start=k_start, k_end=matcher.k_refine, step=max(matcher.zoomout_step, 1),
                                    guide_x=gx, guide_y=gy)
    return out
