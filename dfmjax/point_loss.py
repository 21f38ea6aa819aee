"""A supervised point-wise loss on the network's per-vertex features (issue 14's lever).

The paper's loss sees the features only through their spectral projections: two features
that differ between neighbouring vertices but project to the same ``k = 30`` coefficients
cost nothing. Feature-guided ZoomOut (:mod:`dfmjax.refine`, ``feature_weight``) reads the
features vertex by vertex, by nearest neighbours in feature space; this loss asks for that
directly. For ``S`` ground-truth landmarks of a pair it is the cross-entropy of the
landmark's true vertex among all vertices of the other shape, under the softmax of
``-|a - b|^2 / (temperature * c)`` (an InfoNCE loss on squared distances), for the three
kinds of map, each in the feature pairing its functional map is solved with
(:func:`dfmjax.fmaps.six_fmaps`):

* direct ``m -> n``: ``[F1, F2](m)`` against ``[G1, G2](n)``, landmark ``vts_m[t] -> vts_n[t]``;
* symmetric ``m -> n``: ``[F1, F2](m)`` against ``[G2, G1](n)``, ``vts_m[t] -> sym_n[t]``;
* self-symmetry of ``m``: ``[F1, F2](m)`` against ``[F2, F1](m)``, ``vts_m[t] -> sym_m[t]``.

Features are normalised per channel to unit mean square over the real vertices, so
``|a - b|^2 / c`` is on the scale the refinement compares (:func:`dfmjax.refine.feature_guides`
normalises the same way, but weights each vertex by its area; this loss weighs them equally). Only backbones whose features live on the mesh
vertices (DiffusionNet) can use it: :class:`dfmjax.train_config.TrainConfig` refuses the
others.
"""

from __future__ import annotations

from typing import Tuple

import jax
import jax.numpy as jnp

__all__ = ["channel_normalise", "landmark_nce", "pair_point_loss"]


def channel_normalise(f: jax.Array, mask: jax.Array) -> jax.Array:
    """``(P, c)`` features scaled per channel to unit mean square over the rows where
    ``mask (P,)`` is 1; zero on the other rows."""
    m = mask[:, None].astype(f.dtype)
    f = f * m
    ms = (f * f).sum(0) / jnp.maximum(m.sum(), 1.0)
    return f * jax.lax.rsqrt(ms + 1e-12)


def landmark_nce(src: jax.Array, tgt: jax.Array, tgt_mask: jax.Array, i_src: jax.Array, i_tgt: jax.Array,
                 valid: jax.Array, temperature: float) -> jax.Array:
    """Mean cross-entropy of ``i_tgt`` among ``tgt``'s rows for the queries ``src[i_src]``.

    Args:
      src: ``(P_s, c)``, tgt: ``(P_t, c)`` normalised features (:func:`channel_normalise`).
      tgt_mask: ``(P_t,)`` 1 on real rows (padding is never a candidate).
      i_src, i_tgt: ``(S,) int32`` query rows and their true rows.
      valid: ``(S,)`` 1 where the query counts (both landmarks real).
      temperature: of the softmax over ``-|a - b|^2 / c``.

    Returns:
      scalar float32 (0 when no query is valid).
    """
    c = src.shape[1]
    q = src[i_src]
    d2 = (q * q).sum(1)[:, None] - 2.0 * q @ tgt.T + (tgt * tgt).sum(1)[None, :]
    logits = jnp.where(tgt_mask[None, :] > 0, -d2 / (temperature * c), -1e30)
    lse = jax.nn.logsumexp(logits, axis=1)
    pos = jnp.take_along_axis(logits, i_tgt[:, None], axis=1)[:, 0]
    v = valid.astype(jnp.float32)
    return ((lse - pos) * v).sum() / jnp.maximum(v.sum(), 1.0)


def pair_point_loss(feats_m: Tuple[jax.Array, jax.Array], feats_n: Tuple[jax.Array, jax.Array],
                    mask_m: jax.Array, mask_n: jax.Array, index: Tuple[jax.Array, ...], key: jax.Array,
                    n_samples: int, temperature: float) -> jax.Array:
    """The mean of the direct, symmetric and self-symmetry :func:`landmark_nce` of one pair.

    Args:
      feats_m, feats_n: ``(F1, F2)`` and ``(G1, G2)``, each ``(P, D)`` per-vertex features.
      mask_m, mask_n: ``(P,)`` 1 on real vertices.
      index: ``(vts_m, sym_m, vts_n, sym_n)``, each ``(L,) int32``: the vertex of each
        template landmark (mirrored for ``sym``), -1 where the landmark is a placeholder.
      key: PRNG key of the ``n_samples`` landmarks drawn (with replacement) from the ``L``.
    """
    vts_m, sym_m, vts_n, sym_n = index
    t = jax.random.randint(key, (n_samples,), 0, vts_m.shape[0])
    a, s_m, b, s_n = vts_m[t], sym_m[t], vts_n[t], sym_n[t]
    F1, F2 = (channel_normalise(f, mask_m) for f in feats_m)
    G1, G2 = (channel_normalise(g, mask_n) for g in feats_n)
    F, Fs = jnp.concatenate([F1, F2], 1), jnp.concatenate([F2, F1], 1)
    G, Gs = jnp.concatenate([G1, G2], 1), jnp.concatenate([G2, G1], 1)
    src = jnp.maximum(a, 0)
    terms = (landmark_nce(F, G, mask_n, src, jnp.maximum(b, 0), (a >= 0) & (b >= 0), temperature),
             landmark_nce(F, Gs, mask_n, src, jnp.maximum(s_n, 0), (a >= 0) & (s_n >= 0), temperature),
             landmark_nce(F, Fs, mask_m, src, jnp.maximum(s_m, 0), (a >= 0) & (s_m >= 0), temperature))
    return sum(terms) / 3.0
