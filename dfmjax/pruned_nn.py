"""Exact nearest neighbours by branch and bound over spatial tiles, for large meshes.

At 20k vertices and more, ZoomOut's cost is its nearest-neighbour step, and brute force
(:func:`dfmjax.pointmaps.nn_core`) computes every one of the ``n_a x n_b`` distances. Here:

* the reference points are split into tiles of at most ``tile`` points that lie close together
  on the surface, and the queries into chunks alike (:func:`spatial_tiles`: a balanced
  bisection of a low-frequency spectral embedding along each part's principal direction);
* for each chunk of queries, the tiles are visited in increasing order of a lower bound of
  their distance, and a tile is opened (its distances computed: one small matrix product)
  only while its bound is below the best distance found so far for some query of the chunk
  (:func:`nn_pruned_core`).

The bound of a query ``y`` against a tile with centre ``c`` and radius ``r`` is taken per group
of ``group`` coordinates, ``sum_g max(|y_g - c_g| - r_g, 0)^2``: the triangle inequality in each
coordinate group, summed. In the 30-100 dimensions of ZoomOut one ball is a loose bound (a
tile's radius is several nearest-neighbour distances); per group it is tight enough that a
chunk opens a few percent of the tiles on a 125k-vertex pair
(``benchmarks/results/zoomout_scale.json``).

The search is exact: it returns the same neighbours as brute force, up to float32 rounding
of near-ties (both compute ``|x|^2 - 2 x.y + |y|^2``; a bound is trusted only by a margin of
``1e-5 (|y|^2 + |c|^2)``). Ties go to the lowest index, as in brute force.
"""

from __future__ import annotations

import functools
import math
from typing import Optional

import jax
import jax.numpy as jnp
from jax import lax

__all__ = ["spatial_tiles", "nn_pruned_core", "nn_pruned", "resolve_nn", "first_min_index", "DEFAULT_TILE",
           "DEFAULT_GROUP", "PRUNED_MIN_VERTICES"]

#: Reference points per tile (a ``(tile, chunk)`` distance block per opened tile).
DEFAULT_TILE = 256
#: Coordinates per group of the lower bound.
DEFAULT_GROUP = 10
#: ``nn="auto"`` (:func:`resolve_nn`) searches by branch and bound when both point sets have at
#: least this many points, by brute force below. The pruned search runs its small tile products on
#: one core, brute force its large ones on all: on this 2-core machine, quiet, ZoomOut 30 -> 100
#: step 10 took pruned/brute 1.54x the time at 10k vertices and 0.94x at 15k (one uncommitted
#: measurement on random vertex subsets of a subdivided FAUST_r pair), 0.88x at 20k, 0.29x at 45k
#: and 0.15x at 125k (``benchmarks/results/zoomout_scale.json``).
PRUNED_MIN_VERTICES = 15000


def resolve_nn(nn: str, n_x: int, n_y: int) -> str:
    """``"brute"`` or ``"pruned"`` for a search of ``n_y`` queries among ``n_x`` points:
    ``nn`` itself, or for ``"auto"`` the faster one by :data:`PRUNED_MIN_VERTICES`."""
    if nn not in ("auto", "brute", "pruned"):
        raise ValueError(f"nn must be 'auto', 'brute' or 'pruned', got {nn!r}")
    if nn == "auto":
        return "pruned" if min(n_x, n_y) >= PRUNED_MIN_VERTICES else "brute"
    return nn


def first_min_index(v: jax.Array, axis: int) -> jax.Array:
    """Index of the first minimum along ``axis`` (small arrays only), int32: a min-reduction
    and a masked one (XLA:CPU's variadic argmin is several times slower)."""
    m = jnp.min(v, axis=axis, keepdims=True)
    iota = lax.broadcasted_iota(jnp.int32, v.shape, axis)
    return jnp.min(jnp.where(v <= m, iota, jnp.int32(v.shape[axis])), axis=axis)


def spatial_tiles(coords: jax.Array, mask: Optional[jax.Array] = None, tile: int = DEFAULT_TILE) -> jax.Array:
    """Balanced tiles of nearby points: recursive halving along each part's principal direction.

    Args:
      coords: ``(n, d)`` float32 coordinates that place nearby points of the surface near each
        other (e.g. the first 20 Laplacian eigenvectors).
      mask: optional ``(n,)``; points with mask 0 are left out.
      tile: the most points per tile (static).

    Returns:
      ``(T, B) int32`` point indices, ``T = 2^L`` tiles of ``B <= tile`` entries, ``-1`` where a
      tile has fewer points (padding and masked points). Every kept point appears once.
    """
    coords = jnp.asarray(coords, jnp.float32)
    n, d = coords.shape
    levels = max(0, math.ceil(math.log2(max(n, 1) / tile)))
    T = 2 ** levels
    B = -(-n // T)
    N = T * B
    ok = jnp.ones((n,), bool) if mask is None else jnp.asarray(mask) > 0
    ok = jnp.concatenate([ok, jnp.zeros((N - n,), bool)])
    idx = jnp.where(ok, jnp.arange(N, dtype=jnp.int32), -1)
    p = jnp.concatenate([coords, jnp.zeros((N - n, d), jnp.float32)])
    pos = jnp.arange(N, dtype=jnp.int32)

    def halve(level, state):  # every part of N / 2^level consecutive points into two halves
        p, ok, idx = state
        part = pos // (B * jnp.left_shift(1, levels - level))  # (N,) part of each point, < 2^level
        w = ok.astype(jnp.float32)[:, None]
        seg = functools.partial(jax.ops.segment_sum, segment_ids=part, num_segments=T)
        mu = seg(p * w) / jnp.maximum(seg(w), 1.0)
        q = (p - mu[part]) * w  # centred, zero on left-out points
        v = seg(q * q) + 1e-12  # start: each part's per-coordinate spread

        def power(_, v):  # power iteration for each part's principal direction
            v = seg(q * jnp.sum(q * v[part], 1, keepdims=True))
            return v / (jnp.linalg.norm(v, axis=1, keepdims=True) + 1e-30)

        v = lax.fori_loop(0, 20, power, v)
        proj = jnp.where(ok, jnp.sum(q * v[part], 1), jnp.inf)  # left-out points sort last in their part
        _, _, order = lax.sort((part, proj, pos), num_keys=2)  # by part, then along the direction
        return p[order], ok[order], idx[order]

    _, _, idx = lax.fori_loop(0, levels, halve, (p, ok, idx))
    return idx.reshape(T, B)


def _groups(a: jax.Array, group: int) -> jax.Array:
    """``(..., d)`` -> ``(..., G, group)``, zero-padded to ``G * group`` coordinates."""
    d = a.shape[-1]
    G = -(-d // group)
    a = jnp.pad(a, [(0, 0)] * (a.ndim - 1) + [(0, G * group - d)])
    return a.reshape(a.shape[:-1] + (G, group))


def nn_pruned_core(x: jax.Array, y: jax.Array, tiles_x: jax.Array, chunks_y: jax.Array,
                   group: int = DEFAULT_GROUP) -> jax.Array:
    """Un-jitted body of :func:`nn_pruned`, for use inside other traced code.

    Args:
      x: ``(n, d)`` reference points.
      y: ``(m, d)`` query points.
      tiles_x: ``(T, B)`` indices into ``x`` (:func:`spatial_tiles`; ``-1`` entries and points
        that appear in no tile are never returned).
      chunks_y: ``(Q, c)`` indices into ``y`` processed together (``-1``: none).
      group: coordinates per group of the lower bound (static).

    Returns:
      ``(m,) int32`` indices into ``x``; a query in no chunk gets 0.
    """
    f32 = jnp.float32
    x, y = jnp.asarray(x, f32), jnp.asarray(y, f32)
    m = y.shape[0]
    T = tiles_x.shape[0]
    vx = tiles_x >= 0
    X = jnp.where(vx[..., None], x[jnp.maximum(tiles_x, 0)], 0.0)  # (T, B, d)
    xx = jnp.where(vx, jnp.sum(X * X, -1), jnp.inf)
    Xa = jnp.concatenate([X, xx[..., None]], -1)  # [x, |x|^2]: one product gives |x|^2 - 2 x.y
    cnt = vx.sum(1)
    cent = X.sum(1) / jnp.maximum(cnt, 1)[:, None].astype(f32)  # (T, d)
    cent_g = _groups(cent, group)  # (T, G, group)
    rad_g = jnp.sqrt(jnp.max(jnp.where(vx[..., None], jnp.sum((_groups(X, group) - cent_g[:, None]) ** 2, -1),
                                       0.0), 1))  # (T, G)
    cc_g = jnp.sum(cent_g ** 2, -1)
    cc = cc_g.sum(1)
    empty = cnt == 0

    def per_chunk(idx):
        vy = idx >= 0
        Y = jnp.where(vy[:, None], y[jnp.maximum(idx, 0)], 0.0)  # (c, d)
        yy = jnp.sum(Y * Y, 1)
        Yg = _groups(Y, group)
        dist_g = jnp.sqrt(jnp.maximum(jnp.sum(Yg ** 2, -1)[:, None, :] - 2 * jnp.einsum("cGg,TGg->cTG", Yg, cent_g)
                                      + cc_g[None], 0.0))  # (c, T, G) query to tile centre, per group
        lb = jnp.sum(jnp.maximum(dist_g - rad_g[None], 0.0) ** 2, -1) - 1e-5 * (yy[:, None] + cc[None])
        lb = jnp.where(vy[:, None] & ~empty[None], lb, jnp.inf)  # (c, T) squared lower bounds
        lb_min = lb.min(0)
        order = jnp.argsort(lb_min)
        lb_sorted = lb_min[order]
        Ya = jnp.concatenate([-2.0 * Y, jnp.ones((Y.shape[0], 1), f32)], 1)

        def more(state):  # a tile left whose bound is below some query's best
            t, best, _ = state
            return (t < T) & (lb_sorted[jnp.minimum(t, T - 1)] < jnp.max(jnp.where(vy, best, -jnp.inf)))

        def visit(state):
            t, best, arg = state
            r = order[t]

            def open_tile(_):
                dist = Xa[r] @ Ya.T + yy[None]  # (B, c)
                j = first_min_index(dist, 0)
                d_min = jnp.take_along_axis(dist, j[None], 0)[0]
                cand = tiles_x[r, j]
                better = (d_min < best) | ((d_min == best) & (cand < arg))
                return jnp.where(better, d_min, best), jnp.where(better, cand, arg)

            best, arg = lax.cond(jnp.any(lb[:, r] < best), open_tile, lambda _: (best, arg), None)
            return t + 1, best, arg

        c = idx.shape[0]
        init = (jnp.int32(0), jnp.full((c,), jnp.inf, f32), jnp.full((c,), jnp.iinfo(jnp.int32).max, jnp.int32))
        return lax.while_loop(more, visit, init)[2]

    out = lax.map(per_chunk, chunks_y).reshape(-1)
    flat = chunks_y.reshape(-1)
    out = jnp.where(out == jnp.iinfo(jnp.int32).max, 0, out)
    return jnp.zeros((m,), jnp.int32).at[jnp.where(flat >= 0, flat, m)].set(out, mode="drop")


@functools.partial(jax.jit, static_argnames=("tile", "chunk", "group", "n_coords"))
def nn_pruned(x: jax.Array, y: jax.Array, x_mask: Optional[jax.Array] = None, coords_x: Optional[jax.Array] = None,
              coords_y: Optional[jax.Array] = None, tile: int = DEFAULT_TILE, chunk: int = 128,
              group: int = DEFAULT_GROUP, n_coords: int = 20) -> jax.Array:
    """Exact nearest neighbour in ``x`` of every row of ``y`` (squared Euclidean), by branch and
    bound over spatial tiles (the module docstring); the result of :func:`dfmjax.pointmaps.nn_query`.

    Args:
      x: ``(n, d)`` reference points (searched).
      y: ``(m, d)`` query points.
      x_mask: optional ``(n,)``; rows with mask 0 are never returned.
      coords_x, coords_y: ``(n, d')`` / ``(m, d')`` coordinates the tiles and chunks are cut on
        (default: the first ``n_coords`` columns of ``x`` and ``y``); any choice is exact, a
        choice that keeps nearby points together is fast.
      tile, chunk: points per tile and queries per chunk (static).
      group: coordinates per group of the lower bound (static).

    Returns:
      ``(m,) int32`` indices into ``x``.
    """
    cx = x[:, :n_coords] if coords_x is None else coords_x
    cy = y[:, :n_coords] if coords_y is None else coords_y
    return nn_pruned_core(x, y, spatial_tiles(cx, x_mask, tile), spatial_tiles(cy, None, chunk), group)
