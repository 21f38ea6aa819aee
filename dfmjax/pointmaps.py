"""Point maps from functional maps and back (docs/method.md §3, Inference), in JAX.

Conventions (pyFM's): ``C_ab`` maps functions on a to functions on b, shape
``(k_b, k_a)``; ``p2p_ba`` is a point map from b to a: an int32 array of length
``n_b`` whose entry ``y`` is the index of a vertex of a.

* :func:`nn_query` — exact nearest neighbours by brute force, in bounded-memory
  chunks of queries (never an ``n x m`` distance matrix), jit-compiled (the exact
  search that skips most distances on large meshes: :mod:`dfmjax.pruned_nn`).
* :func:`p2p_from_fmap` — ``C_ab`` to ``p2p_ba``: vertex ``y`` of b goes to the
  vertex ``x`` of a whose row of ``evecs_a C_ab^T`` is nearest to row ``y`` of
  ``evecs_b`` (the convention of pyFM and of the original functional-maps paper).
* :func:`fmap_from_p2p` — ``p2p_ba`` to ``C_ab``, the spectral representation of
  the pull-back of functions by the point map.
"""

from __future__ import annotations

import functools
from typing import Optional

import jax
import jax.numpy as jnp
from jax import lax

from dfmjax.fmaps import projection_matrix
from dfmjax.pruned_nn import first_min_index, nn_pruned_core, resolve_nn, spatial_tiles

__all__ = ["DEFAULT_CHUNK", "nn_query", "nn_search", "p2p_from_fmap", "fmap_from_p2p", "nn_core"]

#: Queries per chunk: a chunk holds an ``(n, chunk)`` float32 distance block
#: (128 x 5,000 x 4 B = 2.6 MB, 128 x 50,000 x 4 B = 26 MB).
DEFAULT_CHUNK = 128


#: Rows of ``x`` per block of the two-level argmin (see :func:`_first_argmin_cols`).
_BLOCK = 32


def _first_argmin_cols(d: jax.Array, block: int = _BLOCK) -> jax.Array:
    """``jnp.argmin(d, axis=0)`` (first index on ties) for ``d (n, c)``, ``n % block == 0``.

    Two levels, so that the full ``(n, c)`` block is read ONCE, by a plain
    min-reduction (which XLA:CPU hands to a vectorised library kernel): block
    minima ``(n / block, c)``; the first block holding the overall minimum; the
    first minimum inside that block (a ``(block, c)`` gather). The first block
    attaining the minimum contains its first occurrence, so ties resolve exactly
    as ``argmin``. (XLA:CPU's variadic argmin reduction, or a second masked
    pass over ``d``, cost about as much as the distance product itself here.)
    """
    n, c = d.shape
    nb = n // block
    block_min = lax.reduce_window(d, jnp.inf, lax.min, (block, 1), (block, 1), "VALID")  # (nb, c)
    best_block = first_min_index(block_min, 0)  # (c,)
    inside = jnp.take_along_axis(d.reshape(nb, block, c), best_block[None, None, :], axis=0)[0]  # (block, c)
    return best_block * block + first_min_index(inside, 0)


def nn_core(x: jax.Array, y: jax.Array, x_mask: Optional[jax.Array] = None, chunk: int = DEFAULT_CHUNK) -> jax.Array:
    """Un-jitted body of :func:`nn_query` (for use inside other traced code)."""
    x = jnp.asarray(x, jnp.float32)
    y = jnp.asarray(y, jnp.float32)
    n, d = x.shape
    m = y.shape[0]
    if y.shape[1] != d:
        raise ValueError(f"x has {d} columns, y has {y.shape[1]}")
    if x_mask is not None:
        keep = jnp.asarray(x_mask) > 0
        x = jnp.where(keep[:, None], x, 0.0)
        xx = jnp.where(keep, jnp.sum(x * x, axis=1), jnp.inf)
    else:
        xx = jnp.sum(x * x, axis=1)
    # Pad the reference rows to a multiple of the argmin block (padding: +inf).
    n_pad = -(-n // _BLOCK) * _BLOCK
    if n_pad != n:
        x = jnp.concatenate([x, jnp.zeros((n_pad - n, d), jnp.float32)], axis=0)
        xx = jnp.concatenate([xx, jnp.full((n_pad - n,), jnp.inf, jnp.float32)])
    # Squared distance up to the per-query constant ||y||^2, as ONE product:
    # [x, ||x||^2] . [-2 y, 1] = ||x||^2 - 2 x.y  (masked / padded rows of x: +inf).
    xa = jnp.concatenate([x, xx[:, None]], axis=1)  # (n_pad, d + 1)
    ya = jnp.concatenate([-2.0 * y, jnp.ones((m, 1), jnp.float32)], axis=1)  # (m, d + 1)
    c = int(max(1, min(chunk, m)))
    n_chunks = -(-m // c)
    pad = n_chunks * c - m
    if pad:
        ya = jnp.concatenate([ya, jnp.zeros((pad, d + 1), jnp.float32)], axis=0)
    blocks = ya.reshape(n_chunks, c, d + 1)

    def one_chunk(yb):
        return _first_argmin_cols(xa @ yb.T)  # (n_pad, c) -> (c,)

    idx = lax.map(one_chunk, blocks).reshape(-1)
    return jnp.minimum(idx[:m], n - 1)


@functools.partial(jax.jit, static_argnames=("chunk",))
def nn_query(x: jax.Array, y: jax.Array, x_mask: Optional[jax.Array] = None, chunk: int = DEFAULT_CHUNK) -> jax.Array:
    """Exact nearest neighbour in ``x`` of every row of ``y`` (squared Euclidean).

    Brute force in float32, computed over chunks of ``chunk`` query rows with
    :func:`jax.lax.map`, so peak memory is ``O(chunk * n)``, not ``O(n * m)``.
    Ties go to the lowest index (as :func:`numpy.argmin`).

    Args:
      x: ``(n, d)`` reference points (searched).
      y: ``(m, d)`` query points.
      x_mask: optional ``(n,)``; rows of ``x`` with mask 0 are never returned
        (if every row is masked the result is 0).
      chunk: queries per chunk (static).

    Returns:
      ``(m,) int32`` indices into ``x``.
    """
    return nn_core(x, y, x_mask, chunk)


def nn_search(nn: str, coords_x, coords_y, x_mask=None, y_mask=None, chunk: int = DEFAULT_CHUNK):
    """``search(x, y) -> (m,) int32``, the nearest neighbour in ``x (n, d)`` of every row of
    ``y (m, d)`` (traceable), by brute force (:func:`nn_core`) or by branch and bound over
    tiles cut once on ``coords_x (n, d')`` / ``coords_y (m, d')``
    (:mod:`dfmjax.pruned_nn`; rows of ``y`` with ``y_mask`` 0 then get 0). ``nn``: ``"brute"``,
    ``"pruned"`` or ``"auto"`` (:func:`dfmjax.pruned_nn.resolve_nn`). For several searches
    over the same points (ZoomOut's iterations), so that the tiles are cut once."""
    if resolve_nn(nn, coords_x.shape[0], coords_y.shape[0]) == "brute":
        return lambda x, y: nn_core(x, y, x_mask, chunk)
    tiles_x = spatial_tiles(coords_x, x_mask)
    chunks_y = spatial_tiles(coords_y, y_mask, chunk)
    return lambda x, y: nn_pruned_core(x, y, tiles_x, chunks_y)


@functools.partial(jax.jit, static_argnames=("chunk", "nn"))
def p2p_from_fmap(
    C_ab: jax.Array,
    evecs_a: jax.Array,
    evecs_b: jax.Array,
    mask_a: Optional[jax.Array] = None,
    chunk: int = DEFAULT_CHUNK,
    guide_a: Optional[jax.Array] = None,
    guide_b: Optional[jax.Array] = None,
    nn: str = "auto",
) -> jax.Array:
    """Point map b -> a from a functional map a -> b (docs/method.md §2).

    Vertex ``y`` of b is sent to the vertex ``x`` of a minimising
    ``|| (evecs_a[:, :k_a] C_ab^T)[x] - evecs_b[y, :k_b] ||^2`` (plus
    ``|| guide_a[x] - guide_b[y] ||^2`` when guides are given).
    For a point map a -> b, pass ``C_ba`` (and swap the bases).

    Args:
      C_ab: ``(k_b, k_a)`` functional map (functions on a -> functions on b).
      evecs_a: ``(n_a, K_a)`` eigenvectors of a, ``K_a >= k_a`` (extra columns ignored).
      evecs_b: ``(n_b, K_b)`` eigenvectors of b, ``K_b >= k_b``.
      mask_a: optional ``(n_a,)``: padded vertices of a (mask 0) are never chosen.
      chunk: queries per chunk.
      guide_a, guide_b: optional ``(n_a, d)`` / ``(n_b, d)`` per-vertex features, already
        weighted, compared beside the spectral embedding (feature-guided ZoomOut's read-out,
        :func:`dfmjax.zoomout.zoomout`).
      nn: the search (:func:`nn_search`; ``"auto"``: branch and bound from
        :data:`dfmjax.pruned_nn.PRUNED_MIN_VERTICES` vertices on, tiles cut on the first 20
        eigenvectors).

    Returns:
      ``p2p_ba (n_b,) int32``, indices into a's vertices.
    """
    k_b, k_a = C_ab.shape
    if evecs_a.shape[1] < k_a or evecs_b.shape[1] < k_b:
        raise ValueError(f"C_ab is {C_ab.shape} but evecs have {evecs_a.shape[1]} / {evecs_b.shape[1]} columns")
    C_ab = jnp.asarray(C_ab, jnp.float32)
    emb_a = jnp.asarray(evecs_a[:, :k_a], jnp.float32) @ C_ab.T  # (n_a, k_b)
    emb_b = jnp.asarray(evecs_b[:, :k_b], jnp.float32)  # (n_b, k_b)
    if guide_a is not None:
        emb_a = jnp.concatenate([emb_a, jnp.asarray(guide_a, jnp.float32)], axis=1)
        emb_b = jnp.concatenate([emb_b, jnp.asarray(guide_b, jnp.float32)], axis=1)
    return nn_search(nn, evecs_a[:, :20], evecs_b[:, :20], mask_a, None, chunk)(emb_a, emb_b)


@jax.jit
def fmap_from_p2p(
    p2p_ba: jax.Array,
    evecs_a: jax.Array,
    evecs_b: jax.Array,
    mass_b: Optional[jax.Array] = None,
    mask_b: Optional[jax.Array] = None,
) -> jax.Array:
    """Functional map a -> b representing the point map ``p2p_ba``.

    A function ``f`` on a is pulled back to b by ``(f o p2p_ba)(y) = f(p2p_ba[y])``;
    ``C_ab`` is the matrix of that operator in the two bases:
    ``C_ab = Phi_b^+ Phi_a[p2p_ba]``, with the pseudo-inverse either

    * **mass-weighted** (``mass_b`` given): ``Phi_b^T diag(mass_b) Phi_a[p2p_ba]``,
      exact for ``mass_b``-orthonormal ``Phi_b`` on the full mesh (as pyFM with ``A2``);
    * **least squares** (``mass_b`` None): ``lstsq(Phi_b, Phi_a[p2p_ba])``, valid
      also for sub-sampled vertices.

    Args:
      p2p_ba: ``(n_b,)`` int indices into a.
      evecs_a: ``(n_a, k_a)``; evecs_b: ``(n_b, k_b)`` (all columns are used).
      mass_b: optional ``(n_b,)`` vertex areas of b.
      mask_b: optional ``(n_b,)``: padded vertices of b (mask 0) are ignored.

    Returns:
      ``C_ab (k_b, k_a)`` float32.
    """
    evecs_a = jnp.asarray(evecs_a, jnp.float32)
    evecs_b = jnp.asarray(evecs_b, jnp.float32)
    pulled = evecs_a[jnp.asarray(p2p_ba)]  # (n_b, k_a)
    if mask_b is not None:
        pulled = jnp.where(jnp.asarray(mask_b)[:, None] > 0, pulled, 0.0)
    if mass_b is not None:
        w = jnp.asarray(mass_b, jnp.float32)
        if mask_b is not None:
            w = jnp.where(jnp.asarray(mask_b) > 0, w, 0.0)
        return evecs_b.T @ (w[:, None] * pulled)
    return projection_matrix(evecs_b, mask_b) @ pulled
