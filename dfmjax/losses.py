"""The supervised spectral loss (docs/method.md §3, Loss).

For one pair, the sum over the six maps of :class:`dfmjax.fmaps.SixMaps` of the
squared Frobenius distance between the predicted and the ground-truth ``C``.
Differentiable with :func:`jax.grad` through the per-row solves of
:func:`dfmjax.fmaps.six_fmaps`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from dfmjax.fmaps import SixMaps

__all__ = ["frobenius_sq", "spectral_loss", "batched_spectral_loss"]


def frobenius_sq(a: jax.Array, b: jax.Array) -> jax.Array:
    """``||a - b||_F^2`` as a float32 scalar (shapes must match)."""
    if a.shape != b.shape:
        raise ValueError(f"shape mismatch: {a.shape} vs {b.shape}")
    return jnp.sum(jnp.square(a - b))


def spectral_loss(pred: SixMaps, gt: SixMaps) -> jax.Array:
    """Sum of the six squared Frobenius distances for ONE pair (unbatched fields).

    Args:
      pred: predicted maps, e.g. from :func:`dfmjax.fmaps.six_fmaps`.
      gt: ground-truth maps with the same shapes.

    Returns:
      a scalar.
    """
    return sum(frobenius_sq(p, g) for p, g in zip(pred, gt))


def batched_spectral_loss(pred: SixMaps, gt: SixMaps) -> jax.Array:
    """Mean over a leading pair axis ``B`` of :func:`spectral_loss`.

    Args:
      pred, gt: SixMaps whose fields have shape ``(B, k_b, k_a)``.

    Returns:
      a scalar: ``mean_b spectral_loss(pred[b], gt[b])``.
    """
    return jnp.mean(jax.vmap(spectral_loss)(pred, gt))
