"""KPConv's pure operations (Thomas et al. 2019): kernel points, influences, convolution,
pooling and up-sampling over padded neighbour lists. No Flax: arrays in, arrays out
(:mod:`dfmjax.features.kpconv` builds the network from them).

The convolution (rigid kernel points, linear influence, sum aggregation): for
a query point ``x`` with neighbours ``y_h`` (within the level's radius) and
features ``f_h``,

    out(x) = sum_h sum_k max(0, 1 - |y_h - x - kp_k| / sigma) * f_h @ W_k

with ``K`` kernel points ``kp_k`` (``W``: ``(K, C_in, C_out)``). At level ``l``
(grid step ``dl_l = dl_0 2^l``) the influence extent is ``sigma = kp_extent *
dl_l`` and the kernel points lie at a mean distance ``kernel_radius * sigma``
from the centre, one of them at the centre (KPConv's ``'center'``
disposition). The disposition is a deterministic optimisation (fixed seed) of
a repulsion potential: reproducible across runs, identical at every level up
to scale.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.errors import DfmError

__all__ = ["kernel_disposition", "kernel_weights", "kpconv_apply", "kpconv", "masked_max_pool", "nearest_upsample"]


# --------------------------------------------------------------------------- kernel points


@functools.lru_cache(maxsize=None)
def _kernel_disposition_cached(num_points: int, seed: int, tries: int) -> np.ndarray:
    from scipy.optimize import minimize

    rng = np.random.default_rng(seed)
    m = num_points - 1  # the first point is fixed at the centre

    def energy(flat):
        x = np.concatenate([np.zeros((1, 3)), flat.reshape(m, 3)])
        d = x[:, None, :] - x[None, :, :]
        r2 = np.sum(d * d, axis=-1) + np.eye(num_points)
        inv = 1.0 / np.sqrt(r2)
        np.fill_diagonal(inv, 0.0)
        # pairwise repulsion + a radial spring (KPConv's potentials)
        e = 0.5 * inv.sum() + 5.0 * np.sum(x * x)
        g = -np.sum(d * (inv**3)[:, :, None], axis=1) + 10.0 * x
        return e, g[1:].ravel()

    best, best_e = None, np.inf
    for _ in range(tries):
        x0 = rng.uniform(-0.7, 0.7, size=(m, 3))
        res = minimize(energy, x0.ravel(), jac=True, method="BFGS", options={"maxiter": 2000, "gtol": 1e-8})
        if res.fun < best_e:
            best, best_e = res.x.reshape(m, 3), res.fun
    pts = np.concatenate([np.zeros((1, 3)), best])
    pts /= np.mean(np.linalg.norm(pts[1:], axis=1))  # mean distance of the outer points = 1
    pts = np.round(pts, 6)
    pts.setflags(write=False)
    return pts


def kernel_disposition(num_points: int = 15, seed: int = 42, tries: int = 4) -> np.ndarray:
    """Deterministic kernel-point disposition, ``(num_points, 3) float64``.

    Point 0 is the centre; the others minimise a pairwise ``1/r`` repulsion plus
    a radial spring (best of ``tries`` BFGS runs from seeded random starts),
    then are scaled so that their mean distance to the centre is 1. Rounded to
    1e-6 so that the result is the same on every machine.
    """
    if num_points < 1:
        raise DfmError(f"num_kernel_points must be >= 1, got {num_points}")
    if num_points == 1:
        return np.zeros((1, 3))
    return _kernel_disposition_cached(int(num_points), int(seed), int(tries))


# --------------------------------------------------------------------------- pure ops


def kernel_weights(
    query_xyz: jax.Array,
    support_xyz: jax.Array,
    neighbors: jax.Array,
    kernel_points: jax.Array,
    extent: float,
) -> jax.Array:
    """Linear kernel-point influences of each neighbour, ``(Q, H, K) float32``.

    Args:
      query_xyz: ``(Q, 3)`` centres of the neighbourhoods.
      support_xyz: ``(S, 3)`` points the neighbours index.
      neighbors: ``(Q, H) int32`` indices into ``support_xyz``; ``S`` is the
        shadow index (no neighbour: influence 0).
      kernel_points: ``(K, 3)`` kernel points (relative to the centre).
      extent: influence extent ``sigma``.

    Returns:
      ``w[q, h, k] = max(0, 1 - |y_h - x_q - kp_k| / sigma)``, 0 for shadows.
    """
    S = support_xyz.shape[0]
    valid = neighbors < S
    nbr = jnp.where(valid, neighbors, 0)
    rel = support_xyz[nbr] - query_xyz[:, None, :]  # (Q, H, 3)
    diff = rel[:, :, None, :] - kernel_points[None, None, :, :]  # (Q, H, K, 3)
    sq = jnp.sum(diff * diff, axis=-1)
    dist = jnp.sqrt(jnp.maximum(sq, 1e-20))  # finite gradient at 0
    w = jnp.maximum(1.0 - dist / extent, 0.0)
    return w * valid[:, :, None].astype(w.dtype)


def kpconv_apply(weights_qhk: jax.Array, neighbors: jax.Array, features: jax.Array, kernel: jax.Array) -> jax.Array:
    """KPConv from precomputed influences.

    Args:
      weights_qhk: ``(Q, H, K)`` from :func:`kernel_weights`.
      neighbors: ``(Q, H) int32`` indices into ``features`` (``S`` = shadow).
      features: ``(S, C)`` support features.
      kernel: ``(K, C, O)`` kernel weights.

    Returns:
      ``(Q, O)``: ``sum_h sum_k w[q,h,k] features[nbr[q,h]] @ kernel[k]``.
    """
    Q, H, K = weights_qhk.shape
    S, C = features.shape
    feat = jnp.concatenate([features, jnp.zeros((1, C), features.dtype)], axis=0)
    nf = feat[jnp.minimum(neighbors, S)]  # (Q, H, C); shadow rows are zero
    wf = jnp.einsum("qhk,qhc->qkc", weights_qhk, nf)  # (Q, K, C)
    return wf.reshape(Q, K * C) @ kernel.reshape(K * C, -1)


def kpconv(
    query_xyz: jax.Array,
    support_xyz: jax.Array,
    neighbors: jax.Array,
    features: jax.Array,
    kernel: jax.Array,
    kernel_points: jax.Array,
    extent: float,
) -> jax.Array:
    """Rigid KPConv with linear influence and sum aggregation, ``(Q, O)``.

    Shapes as in :func:`kernel_weights` and :func:`kpconv_apply`. Pure, jit- and
    vmap-able (vmap over shapes with the same padded sizes).
    """
    w = kernel_weights(query_xyz, support_xyz, neighbors, kernel_points, extent)
    return kpconv_apply(w, neighbors, features, kernel)


def masked_max_pool(features: jax.Array, pools: jax.Array) -> jax.Array:
    """Max over each pooling neighbourhood, ``(Q, C)``; rows with no neighbour give 0.

    ``features``: ``(S, C)``; ``pools``: ``(Q, G) int32`` into ``features``,
    ``S`` = shadow.
    """
    S = features.shape[0]
    valid = pools < S
    g = features[jnp.where(valid, pools, 0)]  # (Q, G, C)
    low = jnp.finfo(features.dtype).min
    m = jnp.max(jnp.where(valid[:, :, None], g, low), axis=1)
    return jnp.where(jnp.any(valid, axis=1)[:, None], m, 0.0)


def nearest_upsample(features: jax.Array, upsamples: jax.Array) -> jax.Array:
    """Features of the nearest coarse point, ``(P_fine, C)``; shadow (= ``S``) gives 0."""
    S, C = features.shape
    feat = jnp.concatenate([features, jnp.zeros((1, C), features.dtype)], axis=0)
    return feat[jnp.minimum(upsamples, S)]
