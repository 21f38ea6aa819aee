"""Point-cloud pyramids for KPConv (numpy/scipy, not differentiated, cached).

A pyramid of ``L`` levels is built from a mesh's vertices, as the KPConv
segmentation pipeline does it (Thomas et al. 2019; GeomFmaps' FAUST_r setup):

1. *Scale normalisation*: the mesh is centred at its area-weighted centroid and
   scaled to unit total area (:func:`dfmjax.mesh.normalize_area`), so that grid
   steps and radii mean the same on every shape.
2. *Grid sub-sampling*: level 0 holds the barycentres of the vertices falling
   in each cell of a voxel grid of step ``dl_0`` (paper: 0.03 on unit-area
   shapes); level ``l + 1`` sub-samples level ``l``'s points with step
   ``dl_{l+1} = 2 dl_l``. Cells are ordered by their integer key and the points
   of a cell are summed in a canonical order, so the result does not depend on
   the order of the input points (bit for bit).
3. *Neighbourhoods*: at level ``l``, the points of level ``l`` within
   ``conv_radius * dl_l`` of each point of level ``l`` (``neighbors_l``), and
   for the strided convolution the points of level ``l`` within the same radius
   of each point of level ``l + 1`` (``pools_l``). Neighbours are sorted by
   distance and cropped to a per-level limit (the nearest ones are kept); rows
   with fewer neighbours are filled with the *shadow index* (the number of
   support points, one past the last real row).
4. *Up-sampling*: for every point of level ``l`` its nearest point of level
   ``l + 1`` (``upsamples_l``), used by nearest up-sampling in the decoder.

Neighbour limits are calibrated from data statistics as KPConv does: a
``keep_ratio`` quantile (KPConv: 0.8) of the neighbour counts over a set of
shapes (:func:`calibrate_limits`). Without limits every row keeps all its
neighbours (the width is then the shape's own maximum).

Array layout of one shape (unpadded, as returned by :func:`build_pyramid`)::

    xyz              (p0, 3)  float32  level-0 points (the feature points)
    vertex_idx       (p0,)    int32    nearest mesh vertex of each level-0 point (ties: see
                                       :func:`nearest_canonical`)
    vertex_to_point  (n,)     int32    nearest level-0 point of each mesh vertex
    points_l         (p_l, 3) float32  level-l points, l = 1..L-1
    neighbors_l      (p_l, h_l)   int32  into level l, shadow = p_l,     l = 0..L-1
    pools_l          (p_{l+1}, g_l) int32 into level l, shadow = p_l,    l = 0..L-2
    upsamples_l      (p_l,)   int32    into level l+1,                   l = 0..L-2

:func:`pad_pyramid` pads every point axis to a fixed size and rewrites shadow
indices to the new (padded) support size; it adds ``mask`` (level 0) and
``mask_l`` (levels 1..L-1), 1 on real points and 0 on padding. Padded rows only
ever reference the shadow, and real rows never reference padded rows.
"""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from scipy.spatial import cKDTree

from dfmjax.cache import cached_arrays, content_key
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, normalize_area

__all__ = [
    "grid_subsample",
    "radius_neighbors",
    "neighbor_counts",
    "build_pyramid",
    "nearest_canonical",
    "pyramid_levels",
    "level_radii",
    "cached_pyramid",
    "calibrate_limits",
    "pyramid_sizes",
    "pad_pyramid",
    "num_levels_of",
]


def grid_subsample(points: np.ndarray, dl: float) -> np.ndarray:
    """Barycentres of the points in each occupied cell of a voxel grid of step ``dl``.

    Args:
      points: ``(n, 3)`` float positions.
      dl: grid step (> 0).

    Returns:
      ``(m, 3) float64`` barycentres, one per occupied cell, ordered by cell
      index (lexicographic in (i, j, k)). Independent of the order of
      ``points``: the grid origin is ``floor(min / dl) * dl`` and each cell's
      points are summed in a canonical (coordinate-sorted) order.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise DfmError(f"grid_subsample: expected a non-empty (n, 3) array, got shape {p.shape}")
    if not dl > 0:
        raise DfmError(f"grid_subsample: grid step must be positive, got {dl}")
    origin = np.floor(p.min(axis=0) / dl) * dl
    ijk = np.floor((p - origin) / dl).astype(np.int64)
    # canonical order: by cell (i, j, k), then by coordinates inside a cell
    order = np.lexsort((p[:, 2], p[:, 1], p[:, 0], ijk[:, 2], ijk[:, 1], ijk[:, 0]))
    ijk, p = ijk[order], p[order]
    new_cell = np.ones(len(p), dtype=bool)
    new_cell[1:] = np.any(ijk[1:] != ijk[:-1], axis=1)
    starts = np.flatnonzero(new_cell)
    sums = np.add.reduceat(p, starts, axis=0)
    counts = np.diff(np.append(starts, len(p)))
    return sums / counts[:, None]


def neighbor_counts(queries: np.ndarray, supports: np.ndarray, radius: float) -> np.ndarray:
    """Number of support points within ``radius`` of each query, ``(q,) int64``."""
    tree = cKDTree(np.asarray(supports, dtype=np.float64))
    return np.asarray(tree.query_ball_point(np.asarray(queries, dtype=np.float64), radius, return_length=True))


def radius_neighbors(
    queries: np.ndarray, supports: np.ndarray, radius: float, limit: Optional[int] = None
) -> np.ndarray:
    """Support points within ``radius`` of each query, nearest first, padded with the shadow index.

    Args:
      queries: ``(q, 3)`` positions.
      supports: ``(s, 3)`` positions.
      radius: neighbourhood radius.
      limit: keep at most this many (the nearest); ``None`` keeps all (the
        width is then the largest count).

    Returns:
      ``(q, h) int32`` indices into ``supports``; missing entries are ``s``
      (the shadow index). ``h = limit`` when given, else the largest count
      (at least 1).
    """
    q = np.asarray(queries, dtype=np.float64)
    s = np.asarray(supports, dtype=np.float64)
    tree = cKDTree(s)
    if limit is None:
        counts = tree.query_ball_point(q, radius, return_length=True)
        limit = max(int(np.max(counts)) if len(counts) else 1, 1)
    limit = int(limit)
    if limit < 1:
        raise DfmError(f"radius_neighbors: neighbour limit must be >= 1, got {limit}")
    k = min(limit, len(s))
    # query returns the k nearest, sorted by distance; beyond the radius the index is len(s)
    _, idx = tree.query(q, k=np.arange(1, k + 1), distance_upper_bound=radius * (1 + 1e-12))
    idx = np.asarray(idx, dtype=np.int64).reshape(len(q), k)
    if k < limit:  # fewer supports than the limit: pad with shadow columns
        idx = np.concatenate([idx, np.full((len(q), limit - k), len(s), dtype=np.int64)], axis=1)
    return idx.astype(np.int32)


def nearest_canonical(queries: np.ndarray, supports: np.ndarray, k: int = 4) -> np.ndarray:
    """Index of the nearest support point of each query, ``(q,) int64``, ties broken canonically.

    Exact ties are common (a grid cell holding two vertices has its barycentre
    half-way between them). Among the supports at the minimal distance (up to
    a relative 1e-9), the lexicographically smallest by coordinates wins, so
    the answer does not depend on the order of ``supports``.
    """
    s = np.asarray(supports, dtype=np.float64)
    k = min(k, len(s))
    d, idx = cKDTree(s).query(np.asarray(queries, dtype=np.float64), k=np.arange(1, k + 1))
    d, idx = np.asarray(d).reshape(len(d), k), np.asarray(idx).reshape(len(d), k)
    rank = np.empty(len(s), dtype=np.int64)
    rank[np.lexsort((s[:, 2], s[:, 1], s[:, 0]))] = np.arange(len(s))
    tie = d <= d[:, :1] * (1 + 1e-9) + 1e-300
    r = np.where(tie, rank[idx], np.iinfo(np.int64).max)
    return idx[np.arange(len(idx)), np.argmin(r, axis=1)]


def pyramid_levels(points: np.ndarray, first_dl: float, num_levels: int) -> List[np.ndarray]:
    """The sub-sampled points of every level, ``[(p_0, 3), ..., (p_{L-1}, 3)]`` float64.

    Level 0 is ``points`` sub-sampled with step ``first_dl``; level ``l``
    sub-samples level ``l - 1`` with step ``first_dl * 2**l``.
    """
    if num_levels < 1:
        raise DfmError(f"num_levels must be >= 1, got {num_levels}")
    if first_dl is None or not first_dl > 0:
        raise DfmError(f"the first grid step must be positive, got {first_dl}")
    levels = [grid_subsample(points, first_dl)]
    for l in range(1, num_levels):
        levels.append(grid_subsample(levels[-1], first_dl * 2**l))
    return levels


def _normalized_vertices(vertices: np.ndarray, faces: np.ndarray, normalize: bool) -> np.ndarray:
    if not normalize:
        return np.asarray(vertices, dtype=np.float64)
    return normalize_area(Mesh(vertices, faces)).vertices


def build_pyramid(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    first_dl: float,
    num_levels: int,
    conv_radius: float,
    neighbor_limits: Optional[Sequence[int]] = None,
    pool_limits: Optional[Sequence[int]] = None,
    normalize: bool = True,
) -> Dict[str, np.ndarray]:
    """The KPConv input pyramid of one mesh (unpadded; layout in the module docstring).

    Args:
      vertices: ``(n, 3)`` mesh vertices.
      faces: ``(m, 3)`` triangles (used for the unit-area scaling).
      first_dl: level-0 grid step on the normalised shape (paper: 0.03).
      num_levels: number of levels ``L``.
      conv_radius: neighbourhood radius at level ``l`` in units of ``dl_l``
        (KPConv/GeomFmaps: 2.5).
      neighbor_limits: ``L`` maximal neighbourhood sizes (``None``: keep all).
      pool_limits: ``L - 1`` maximal pooling-neighbourhood sizes.
      normalize: centre and scale the mesh to unit area first.

    Returns:
      dict of numpy arrays (see the module docstring).
    """
    v = _normalized_vertices(vertices, faces, normalize)
    levels = pyramid_levels(v, first_dl, num_levels)
    L = len(levels)
    if neighbor_limits is not None and len(neighbor_limits) != L:
        raise DfmError(f"neighbor_limits has {len(neighbor_limits)} entries for {L} levels")
    if pool_limits is not None and len(pool_limits) != L - 1:
        raise DfmError(f"pool_limits has {len(pool_limits)} entries for {L - 1} pooling steps")
    radii = level_radii(first_dl, conv_radius, L)
    out: Dict[str, np.ndarray] = {"xyz": levels[0].astype(np.float32)}
    out["vertex_idx"] = nearest_canonical(levels[0], v).astype(np.int32)
    out["vertex_to_point"] = cKDTree(levels[0]).query(v)[1].astype(np.int32)
    for l in range(L):
        if l > 0:
            out[f"points_{l}"] = levels[l].astype(np.float32)
        lim = None if neighbor_limits is None else neighbor_limits[l]
        out[f"neighbors_{l}"] = radius_neighbors(levels[l], levels[l], radii[l], lim)
        if l < L - 1:
            plim = None if pool_limits is None else pool_limits[l]
            out[f"pools_{l}"] = radius_neighbors(levels[l + 1], levels[l], radii[l], plim)
            out[f"upsamples_{l}"] = cKDTree(levels[l + 1]).query(levels[l])[1].astype(np.int32)
    return out


def level_radii(first_dl: float, conv_radius: float, num_levels: int) -> List[float]:
    """Neighbourhood radius of every level: ``conv_radius * first_dl * 2**l``."""
    return [conv_radius * first_dl * 2**l for l in range(num_levels)]


def num_levels_of(inputs: Dict[str, np.ndarray]) -> int:
    """The number of levels ``L`` of a pyramid dict (padded or not)."""
    return sum(1 for k in inputs if k.startswith("neighbors_"))


def cached_pyramid(mesh: Mesh, use_cache: bool = True, **params) -> Dict[str, np.ndarray]:
    """:func:`build_pyramid` of ``mesh`` cached on disk under ``kpconv_pyramid/``.

    The key hashes the vertices, the faces and every parameter, so a changed
    mesh or setting never reads a stale entry.
    """
    norm = {k: (list(v) if isinstance(v, (tuple, list)) else v) for k, v in params.items()}
    key = content_key(mesh.vertices, mesh.faces, version=1, **norm)
    return cached_arrays(
        "kpconv_pyramid", key, lambda: build_pyramid(mesh.vertices, mesh.faces, **params), use_cache=use_cache
    )


def calibrate_limits(
    meshes: Sequence[Mesh],
    *,
    first_dl: float,
    num_levels: int,
    conv_radius: float,
    keep_ratio: float = 0.8,
    normalize: bool = True,
) -> Tuple[Tuple[int, ...], Tuple[int, ...]]:
    """Neighbour limits from data statistics, as KPConv calibrates them.

    For every level, the ``keep_ratio`` quantile (KPConv: 0.8) of the number
    of neighbours within the level's radius, over all points of all
    ``meshes``; likewise for the pooling neighbourhoods.

    Returns:
      ``(neighbor_limits, pool_limits)``: ``L`` and ``L - 1`` ints (each >= 1).
    """
    if not 0 < keep_ratio <= 1:
        raise DfmError(f"keep_ratio must be in (0, 1], got {keep_ratio}")
    if len(meshes) == 0:
        raise DfmError("calibrate_limits needs at least one mesh")
    conv: List[List[np.ndarray]] = [[] for _ in range(num_levels)]
    pool: List[List[np.ndarray]] = [[] for _ in range(max(num_levels - 1, 0))]
    for mesh in meshes:
        v = _normalized_vertices(mesh.vertices, mesh.faces, normalize)
        levels = pyramid_levels(v, first_dl, num_levels)
        radii = level_radii(first_dl, conv_radius, num_levels)
        for l in range(num_levels):
            conv[l].append(neighbor_counts(levels[l], levels[l], radii[l]))
            if l < num_levels - 1:
                pool[l].append(neighbor_counts(levels[l + 1], levels[l], radii[l]))

    def q(counts):
        return max(int(np.ceil(np.quantile(np.concatenate(counts), keep_ratio))), 1)

    return tuple(q(c) for c in conv), tuple(q(c) for c in pool)


def pyramid_sizes(inputs: Dict[str, np.ndarray]) -> Dict[str, int]:
    """Sizes of the paddable axes of one shape's pyramid.

    Keys: ``p`` (level-0 points), ``p1``..``p{L-1}`` (level points), ``h0``..
    (neighbour widths), ``g0``.. (pooling widths), ``n`` (mesh vertices).
    """
    L = num_levels_of(inputs)
    s = {"p": int(inputs["xyz"].shape[0]), "n": int(inputs["vertex_to_point"].shape[0])}
    for l in range(L):
        if l > 0:
            s[f"p{l}"] = int(inputs[f"points_{l}"].shape[0])
        s[f"h{l}"] = int(inputs[f"neighbors_{l}"].shape[1])
        if l < L - 1:
            s[f"g{l}"] = int(inputs[f"pools_{l}"].shape[1])
    return s


def _pad_rows(a: np.ndarray, rows: int, value) -> np.ndarray:
    if rows < a.shape[0]:
        raise DfmError(f"cannot pad an axis of size {a.shape[0]} down to {rows}")
    pad = [(0, rows - a.shape[0])] + [(0, 0)] * (a.ndim - 1)
    return np.pad(a, pad, constant_values=value)


def _pad_index(idx: np.ndarray, rows: int, cols: int, old_shadow: int, new_shadow: int) -> np.ndarray:
    if cols < idx.shape[1]:
        raise DfmError(f"cannot pad a neighbourhood width of {idx.shape[1]} down to {cols}")
    out = np.where(idx >= old_shadow, new_shadow, idx).astype(np.int32)
    out = np.pad(out, [(0, 0), (0, cols - idx.shape[1])], constant_values=new_shadow)
    return _pad_rows(out, rows, new_shadow)


def pad_pyramid(inputs: Dict[str, np.ndarray], sizes: Dict[str, int]) -> Dict[str, np.ndarray]:
    """Pad one shape's pyramid to ``sizes`` (each at least :func:`pyramid_sizes`).

    Point rows are padded with zeros, index arrays with the new shadow index
    (the padded support size), ``vertex_idx``/``vertex_to_point`` with 0; shadow
    entries of real rows are rewritten to the new shadow. Adds ``mask``
    ``(P,)`` and ``mask_l`` ``(P_l,)`` float32 (1 real, 0 padding). Keys of
    ``sizes`` that are missing keep the shape's own size.
    """
    own = pyramid_sizes(inputs)
    S = {k: int(sizes.get(k, v)) for k, v in own.items()}
    L = num_levels_of(inputs)
    p_old = [own["p"]] + [own[f"p{l}"] for l in range(1, L)]
    p_new = [S["p"]] + [S[f"p{l}"] for l in range(1, L)]
    out: Dict[str, np.ndarray] = {}
    out["xyz"] = _pad_rows(inputs["xyz"].astype(np.float32), p_new[0], 0.0)
    out["vertex_idx"] = _pad_rows(inputs["vertex_idx"].astype(np.int32), p_new[0], 0)
    out["vertex_to_point"] = _pad_rows(inputs["vertex_to_point"].astype(np.int32), S["n"], 0)
    out["mask"] = (np.arange(p_new[0]) < p_old[0]).astype(np.float32)
    for l in range(L):
        if l > 0:
            out[f"points_{l}"] = _pad_rows(inputs[f"points_{l}"].astype(np.float32), p_new[l], 0.0)
            out[f"mask_{l}"] = (np.arange(p_new[l]) < p_old[l]).astype(np.float32)
        out[f"neighbors_{l}"] = _pad_index(inputs[f"neighbors_{l}"], p_new[l], S[f"h{l}"], p_old[l], p_new[l])
        if l < L - 1:
            out[f"pools_{l}"] = _pad_index(inputs[f"pools_{l}"], p_new[l + 1], S[f"g{l}"], p_old[l], p_new[l])
            up = inputs[f"upsamples_{l}"].astype(np.int32)
            out[f"upsamples_{l}"] = _pad_rows(up, p_new[l], p_new[l + 1])
    return out
