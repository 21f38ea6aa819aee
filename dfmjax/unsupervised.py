"""Unsupervised losses for the six maps: structure, orientation and feature coupling.

No correspondence file is read. Every term is a property the true maps of a pair of
bilaterally symmetric, near-isometric shapes have, computed from the network's own
outputs (the six regularised maps of :func:`dfmjax.fmaps.six_fmaps` and the per-point
features they come from):

============== ===================================================================
term           what it asks (maps in the ``C_ab`` convention, ``(k_b, k_a)``)
============== ===================================================================
bijectivity    ``C_nm C_mn ~ I`` and ``C_mn C_nm ~ I``, for direct and symmetric maps
orthogonality  ``C^T C ~ I`` for all six (near-isometries of unit-area shapes with
               mass-orthonormal bases preserve the L2 inner product)
involution     ``C_m C_m ~ I``, ``C_n C_n ~ I`` (a reflection applied twice)
consistency    ``S_mn ~ D_mn C_m ~ C_n D_mn`` (and N to M alike): the symmetric map is
               the direct map composed with either shape's self-symmetry
orientation    direct maps orientation-preserving, symmetric and self maps
               orientation-reversing (Ren et al. 2018; see below). This is what
               separates a left-to-left map from a left-to-right one and keeps the
               self maps away from the identity: nothing else in the list does.
coupling       a soft point map from the learned features, pushed through the
               eigenbasis, agrees with the functional map (ULRSSM's spatial-spectral
               coupling), on ``n_samples`` random points of each shape.
============== ===================================================================

Each structural term is a squared Frobenius norm divided by ``k`` (so the zero map
against ``I`` costs 1); the orientation term is a relative residual in ``[0, ~2]``
(0 for a map that carries the orientation as asked, ~2 for one that carries it the
opposite way), so the default weights of 1 weigh the terms alike.

**Orientation operators.** For a function ``f`` on a surface with outward normal
``N``, ``Omega_f(g) = N . (grad f x grad g)``. In a mass-orthonormal basis ``Phi``
(``k`` functions) it is the ``(k, k)`` matrix
``Omega_f[i, j] = <phi_i, N . (grad f x grad phi_j)>_M``; with ``f = Phi f_hat`` it is
linear in ``f_hat``: ``Omega_f = sum_l T[:, :, l] f_hat[l]`` for the per-shape tensor
``T[i, j, l] = <phi_i, N . (grad phi_l x grad phi_j)>_M`` (:func:`orientation_tensor`,
numpy, from the tangent-frame gradient operator of :mod:`dfmjax.features.operators`).
A map ``C_ab`` that carries descriptor ``x`` on a to ``y`` on b preserves orientation
when ``C Omega^a_x = Omega^b_y C`` and reverses it when ``C Omega^a_x = -Omega^b_y C``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Dict, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.cache import cached_arrays, content_key
from dfmjax.errors import DfmError
from dfmjax.features.operators import gradient_matrices, mesh_operators
from dfmjax.fmaps import SixMaps, project_with_pinv, six_fmaps, spectral_projection
from dfmjax.mesh import normalize_area

__all__ = [
    "UnsupervisedConfig",
    "orientation_tensor",
    "orientation_operators",
    "orientation_residual",
    "orientation_residual_from_tensors",
    "bijectivity_loss",
    "orthogonality_loss",
    "involution_loss",
    "consistency_loss",
    "coupling_residual",
    "soft_point_map",
    "pair_terms",
    "TERMS",
]

TERMS = ("bijectivity", "orthogonality", "involution", "consistency", "orientation", "coupling")


@dataclasses.dataclass(frozen=True)
class UnsupervisedConfig:
    """Weights and settings of the unsupervised loss.

    Attributes:
      bijectivity, orthogonality, involution, consistency, orientation, coupling:
        weights of the terms (module docstring); 0 switches a term off.
      n_samples: points sampled per shape and step for the coupling term (its cost grows
        as n_samples²: 1000 samples made it 90% of an unsupervised step on 2 CPU cores).
      temperature: softmax temperature of the soft point map on cosine similarities.
    """

    bijectivity: float = 1.0
    orthogonality: float = 1.0
    involution: float = 1.0
    consistency: float = 1.0
    orientation: float = 1.0
    coupling: float = 1.0
    n_samples: int = 500
    temperature: float = 0.07

    @staticmethod
    def from_items(items) -> "UnsupervisedConfig":
        """From the ``(name, value)`` pairs of ``TrainConfig.loss_cfg`` (unknown names refused)."""
        d = dict(items or ())
        unknown = set(d) - {f.name for f in dataclasses.fields(UnsupervisedConfig)}
        if unknown:
            raise DfmError(f"unknown unsupervised loss option(s): {', '.join(sorted(unknown))}")
        cfg = UnsupervisedConfig(**d)
        if any(getattr(cfg, t) < 0 for t in TERMS):
            raise DfmError("unsupervised loss weights must be >= 0")
        if cfg.n_samples < 2 or cfg.temperature <= 0:
            raise DfmError("unsupervised loss: n_samples must be >= 2 and temperature > 0")
        return cfg


# ----------------------------------------------------------------------------- geometry (numpy)


def orientation_tensor(mesh, evecs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """``T (k, k, k) float32`` with ``T[i, j, l] = <phi_i, N . (grad phi_l x grad phi_j)>_M``.

    Args:
      mesh: the shape (any scale; it is normalised to unit area as the basis is).
      evecs: ``(n, k)`` mass-orthonormal eigenvectors of the unit-area shape.
      mass: ``(n,)`` lumped vertex areas of the unit-area shape.

    Gradients are the per-vertex tangent-frame gradients of
    :func:`dfmjax.features.operators.mesh_operators` (right-handed frames about the
    outward normal, so ``N . (a x b) = a_x b_y - a_y b_x`` in frame coordinates).
    Antisymmetric in ``(l, j)``.
    """
    phi = np.asarray(evecs, np.float64)
    w = np.asarray(mass, np.float64)[:, None] * phi  # (n, k): M phi_i

    def compute():
        m = normalize_area(mesh)
        gx_m, gy_m = gradient_matrices(mesh_operators(m), m.n_vertices)
        gx, gy = gx_m @ phi, gy_m @ phi  # (n, k)
        t = np.einsum("vi,vl,vj->ijl", w, gx, gy, optimize=True)
        return {"t": (t - np.swapaxes(t, 1, 2)).astype(np.float32)}

    key = content_key(mesh.vertices, mesh.faces, phi.astype(np.float32), kind="orientation_tensor", v=1)
    return cached_arrays("orientation", key, compute)["t"]


# ----------------------------------------------------------------------------- terms (jax)


def _fro_k(a: jax.Array) -> jax.Array:
    """``||a||_F^2 / k`` for a ``(k, k)`` matrix."""
    return jnp.sum(jnp.square(a)) / a.shape[-1]


def bijectivity_loss(c_ab: jax.Array, c_ba: jax.Array) -> jax.Array:
    """``(||C_ba C_ab - I||^2 + ||C_ab C_ba - I||^2) / k`` for ``C_ab (k_b, k_a)``, ``C_ba (k_a, k_b)``."""
    eye_a, eye_b = jnp.eye(c_ab.shape[1]), jnp.eye(c_ab.shape[0])
    return _fro_k(c_ba @ c_ab - eye_a) + _fro_k(c_ab @ c_ba - eye_b)


def orthogonality_loss(c: jax.Array) -> jax.Array:
    """``||C^T C - I||^2 / k`` for a ``(k_b, k_a)`` map."""
    return _fro_k(c.T @ c - jnp.eye(c.shape[1]))


def involution_loss(c_self: jax.Array) -> jax.Array:
    """``||C C - I||^2 / k`` for a self map ``(k, k)``."""
    return _fro_k(c_self @ c_self - jnp.eye(c_self.shape[0]))


def consistency_loss(maps: SixMaps) -> jax.Array:
    """The symmetric maps against the direct maps composed with the self maps (both orders).

    ``S_mn ~ D_mn C_m`` (reflect on M, then go direct) and ``S_mn ~ C_n D_mn`` (go direct,
    then reflect on N); likewise ``S_nm ~ D_nm C_n ~ C_m D_nm``.
    """
    d_mn, d_nm, s_mn, s_nm, c_m, c_n = maps
    return (_fro_k(s_mn - d_mn @ c_m) + _fro_k(s_mn - c_n @ d_mn)
            + _fro_k(s_nm - d_nm @ c_n) + _fro_k(s_nm - c_m @ d_nm)) / 2.0


def orientation_operators(t: jax.Array, desc: jax.Array) -> jax.Array:
    """``(D, k, k)`` operators ``Omega_{f_d}`` of the ``D`` descriptors ``desc (k, D)`` (spectral
    coefficients on the same basis as ``t (k, k, k)``)."""
    return jnp.einsum("ijl,ld->dij", t, desc)


def orientation_residual(c_ab: jax.Array, om_a: jax.Array, om_b: jax.Array, sign: float) -> jax.Array:
    """Relative residual of ``C Omega^a_d = sign * Omega^b_d C`` over the descriptors ``d``.

    Args:
      c_ab: ``(k_b, k_a)`` map; om_a: ``(D, k_a, k_a)``; om_b: ``(D, k_b, k_b)`` operators of
        the descriptors that ``c_ab`` carries from a to b, channel by channel.
      sign: +1 (orientation-preserving) or -1 (reversing).

    Returns ``sum_d ||C Om_a_d - s Om_b_d C||^2 / sum_d (||C Om_a_d||^2 + ||Om_b_d C||^2)``:
    0 when the orientation is carried as asked, about 2 when carried the other way.
    """
    lhs = jnp.einsum("ij,djk->dik", c_ab, om_a)
    rhs = jnp.einsum("dij,jk->dik", om_b, c_ab)
    num = jnp.sum(jnp.square(lhs - sign * rhs))
    den = jnp.sum(jnp.square(lhs)) + jnp.sum(jnp.square(rhs))
    return num / (den + 1e-12)


def orientation_residual_from_tensors(c_ab: jax.Array, t_a: jax.Array, t_b: jax.Array, desc_a: jax.Array,
                                      desc_b: jax.Array, sign: float) -> jax.Array:
    """:func:`orientation_residual` of the descriptors ``desc_a (k_a, D)`` / ``desc_b (k_b, D)``
    (channel ``d`` of a carried to channel ``d`` of b), without forming their operators.

    With ``Omega^a_d = sum_l t_a[:, :, l] desc_a[l, d]``, ``C Omega^a_d = sum_l X_l desc_a[l, d]``
    for ``X_l = C t_a[:, :, l]`` and ``Omega^b_d C = sum_l Y_l desc_b[l, d]`` for
    ``Y_l = t_b[:, :, l] C``, so every sum over the channels is an inner product of the Gram
    matrices ``Q = [X Y]^T [X Y]`` (``(k_a + k_b)^2``) with ``desc desc^T``:
    ``den = <Q_aa, A A^T> + <Q_bb, B B^T>`` and ``num = den - 2 sign <Q_ab, A B^T>``.
    The same value as the explicit form, in ``O(k^4 + k^2 D)`` instead of ``O(k^3 D)`` and no
    ``(k, k, D)`` intermediates (the form :func:`pair_terms` uses).

    Args:
      c_ab: ``(k_b, k_a)``; t_a / t_b: ``(k, k, k)`` tensors (:func:`orientation_tensor`) of a / b.
      desc_a, desc_b: spectral coefficients ``(k_a, D)``, ``(k_b, D)``; sign: +1 or -1.
    """
    kb, ka = c_ab.shape
    x = (c_ab @ t_a.reshape(ka, ka * ka)).reshape(kb * ka, ka)  # columns: vec(C t_a[:, :, l])
    y = jnp.einsum("ipl,pj->ijl", t_b, c_ab).reshape(kb * ka, kb)  # columns: vec(t_b[:, :, l] C)
    den = jnp.sum((x.T @ x) * (desc_a @ desc_a.T)) + jnp.sum((y.T @ y) * (desc_b @ desc_b.T))
    cross = jnp.sum((x.T @ y) * (desc_a @ desc_b.T))
    return (den - 2.0 * sign * cross) / (den + 1e-12)


def _unit(f: jax.Array) -> jax.Array:
    return f / (jnp.linalg.norm(f, axis=-1, keepdims=True) + 1e-8)


def soft_point_map(f_src: jax.Array, f_tgt: jax.Array, temperature: float) -> jax.Array:
    """``(S_tgt, S_src)`` row-stochastic soft map from target points to source points.

    Row ``y`` is ``softmax_x(<f_tgt[y], f_src[x]> / temperature)`` on L2-normalised
    features ``(S, D)``: it pulls functions back, ``f_tgt_values = Pi @ f_src_values``.
    """
    return jax.nn.softmax(_unit(f_tgt) @ _unit(f_src).T / temperature, axis=1)


def coupling_residual(c_ab: jax.Array, phi_a: jax.Array, phi_b: jax.Array, pi_ba: jax.Array) -> jax.Array:
    """``||Phi_b C_ab - Pi Phi_a||^2 / (S_b k)``: the functional map against the soft map.

    Args:
      c_ab: ``(k_b, k_a)``; phi_a: ``(S_a, k_a)`` / phi_b: ``(S_b, k_b)`` eigenvectors at the
        sampled points; pi_ba: ``(S_b, S_a)`` soft map (:func:`soft_point_map`).
    """
    r = phi_b @ c_ab - pi_ba @ phi_a
    return jnp.sum(jnp.square(r)) / (phi_b.shape[0] * c_ab.shape[1])


def _project(f: jax.Array, rec, k: int) -> jax.Array:
    """``(k, D)`` spectral coefficients of ``f (P, D)``: the record's precomputed pseudo-inverse
    (``fm_pinv``, :func:`dfmjax.batching.shape_record`) when present, else an SVD."""
    if "fm_pinv" in rec:
        return project_with_pinv(f, rec["fm_pinv"][:k], rec["mask"])
    return spectral_projection(f, rec["fm_evecs"][:, :k], rec["mask"])


def _sample(key: jax.Array, mask: jax.Array, n: int) -> jax.Array:
    """``(n,)`` indices of real points (``mask > 0``), drawn uniformly with replacement."""
    p = mask / jnp.sum(mask)
    return jax.random.choice(key, mask.shape[0], (n,), replace=True, p=p)


def pair_terms(feats_m: Tuple[jax.Array, jax.Array], feats_n: Tuple[jax.Array, jax.Array], rec_m, rec_n,
               k: int, lam: float, cfg: UnsupervisedConfig, key: jax.Array) -> Tuple[SixMaps, Dict[str, jax.Array]]:
    """The six maps of ONE pair and the unweighted unsupervised terms.

    Args:
      feats_m / feats_n: ``(F1, F2)`` / ``(G1, G2)``, each ``(P, D)`` per-point features.
      rec_m / rec_n: shape records with ``fm_evecs (P, k)``, ``fm_evals (k,)``, ``mask (P,)``
        and ``fm_orient (k, k, k)`` (:func:`orientation_tensor`).
      k, lam: map size and regulariser weight of the map layer.
      key: PRNG key of the coupling term's point samples.

    Returns:
      ``(maps, terms)``: the :class:`SixMaps` and ``{term: scalar}`` for :data:`TERMS`.
    """
    ev_m, ev_n = rec_m["fm_evecs"][:, :k], rec_n["fm_evecs"][:, :k]
    F1, F2 = (_project(f, rec_m, k) for f in feats_m)
    G1, G2 = (_project(g, rec_n, k) for g in feats_n)
    maps = six_fmaps(F1, F2, G1, G2, rec_m["fm_evals"][:k], rec_n["fm_evals"][:k], lam)
    d_mn, d_nm, s_mn, s_nm, c_m, c_n = maps

    terms = {
        "bijectivity": (bijectivity_loss(d_mn, d_nm) + bijectivity_loss(s_mn, s_nm)) / 2.0,
        "orthogonality": sum(orthogonality_loss(c) for c in maps) / 6.0,
        "involution": (involution_loss(c_m) + involution_loss(c_n)) / 2.0,
        "consistency": consistency_loss(maps),
    }

    t_m, t_n = rec_m["fm_orient"][:k, :k, :k], rec_n["fm_orient"][:k, :k, :k]
    # descriptor channels: (F1, F2) on M carried to (G1, G2) on N by a direct map, to (G2, G1)
    # by a symmetric one; a self map carries (F1, F2) to (F2, F1)
    fm_, fm_sw_ = jnp.concatenate([F1, F2], axis=1), jnp.concatenate([F2, F1], axis=1)
    gn_, gn_sw_ = jnp.concatenate([G1, G2], axis=1), jnp.concatenate([G2, G1], axis=1)
    orient = orientation_residual_from_tensors
    terms["orientation"] = (
        orient(d_mn, t_m, t_n, fm_, gn_, +1.0)
        + orient(d_nm, t_n, t_m, gn_, fm_, +1.0)
        + orient(s_mn, t_m, t_n, fm_, gn_sw_, -1.0)
        + orient(s_nm, t_n, t_m, gn_, fm_sw_, -1.0)
        + orient(c_m, t_m, t_m, fm_, fm_sw_, -1.0)
        + orient(c_n, t_n, t_n, gn_, gn_sw_, -1.0)
    ) / 6.0

    km, kn = jax.random.split(key)
    im, in_ = _sample(km, rec_m["mask"], cfg.n_samples), _sample(kn, rec_n["mask"], cfg.n_samples)
    # unit (F1, F2) at M's samples, (G1, G2) at N's; swapping the halves keeps the norm
    um, un = _unit(jnp.concatenate(feats_m, axis=1)[im]), _unit(jnp.concatenate(feats_n, axis=1)[in_])
    half = feats_m[0].shape[1]
    swap = lambda u: jnp.concatenate([u[:, half:], u[:, :half]], axis=1)  # noqa: E731
    pm, pn = ev_m[im], ev_n[in_]
    tau = cfg.temperature
    # soft_point_map(f_src, f_tgt) is the row softmax of unit(f_tgt) unit(f_src)^T: the maps
    # between M and N in both directions share one similarity matrix (a column softmax gives
    # the other direction), and <swap(g), f> = <g, swap(f)> makes the symmetric pair share one too
    l_direct = un @ um.T / tau  # (S_n, S_m): (G1, G2) against (F1, F2)
    l_sym = swap(un) @ um.T / tau  # (G2, G1) against (F1, F2), = ((G1, G2) against (F2, F1))^T
    rows, cols = (lambda l: jax.nn.softmax(l, axis=1)), (lambda l: jax.nn.softmax(l, axis=0).T)  # noqa: E731
    terms["coupling"] = (
        coupling_residual(d_mn, pm, pn, rows(l_direct))
        + coupling_residual(d_nm, pn, pm, cols(l_direct))
        + coupling_residual(s_mn, pm, pn, rows(l_sym))
        + coupling_residual(s_nm, pn, pm, cols(l_sym))
        + coupling_residual(c_m, pm, pm, rows(swap(um) @ um.T / tau))
        + coupling_residual(c_n, pn, pn, rows(swap(un) @ un.T / tau))
    ) / 6.0
    return maps, terms


def weighted_total(terms: Dict[str, jax.Array], cfg: UnsupervisedConfig) -> jax.Array:
    """``sum_t weight_t * term_t`` over :data:`TERMS` (terms with weight 0 are skipped)."""
    return sum(getattr(cfg, t) * terms[t] for t in TERMS if getattr(cfg, t) > 0)


def loss_items(cfg: UnsupervisedConfig) -> Tuple[Tuple[str, Any], ...]:
    """The non-default fields of ``cfg`` as sorted ``(name, value)`` pairs (for configs)."""
    default = UnsupervisedConfig()
    return tuple(sorted((f.name, getattr(cfg, f.name)) for f in dataclasses.fields(cfg)
                        if getattr(cfg, f.name) != getattr(default, f.name)))
