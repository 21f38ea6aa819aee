"""Axiomatic functional-map baselines (no learning): WKS descriptors, Ren et al. 2018's
orientation term, ZoomOut refinement. (pyFM's own pipeline, the external peer the
benchmarks and tests compare with, is ``benchmarks/pyfm_peer.py``, outside the library.)

Vocabulary (pyFM's): ``C_ab`` maps functions on a to functions on b, shape
``(k_b, k_a)``; ``p2p_ba`` is a point map from b to a (length ``n_b``, indices
into a). The point map a -> b that the evaluation scores (``p2p_ab``) therefore
comes from ``C_ba``: every solve below is done from b to a.

The energy (Nogneng & Ovsjanikov 2017, Ren et al. 2018, as in pyFM 1.3's
``FunctionalMapping.fit``), with ``A (k_a, p)``/``B (k_b, p)`` the projected
descriptors, ``D^a_i``/``D^b_i`` their multiplication operators and
``O^a_i``/``O^b_i`` their orientation operators (all ``k x k``)::

    E(C) =  a_descr  * 1/2 ||C A - B||^2
          + a_lap    * 1/2 sum_ij M_ij C_ij^2                 (Laplacian commutativity)
          + a_dcomm  * 1/2 sum_i ||C D^a_i - D^b_i C||^2      (descriptor commutativity)
          + a_orient * 1/2 sum_i ||C O^a_i - s O^b_i C||^2    (orientation)

with ``s = +1`` for an orientation-PRESERVING map (a direct map) and ``s = -1``
for an orientation-REVERSING one (a symmetric map, a self-symmetry). ``M`` is
the resolvent mask of Ren et al. 2019 (pyFM's default) or the plain squared
eigenvalue differences. Each ``a_*`` is the user weight divided by the sum of
the weights and by a normaliser ``tau`` of its term (pyFM's ``canonical_taus``),
so only the weights' ratios matter. The first column of ``C`` (the image of
the constant function) is fixed to ``sign * sqrt(area_b / area_a) e_0``, the
rest starts at zero and is optimised with L-BFGS (:mod:`jaxopt`) in one
jit-compiled function.

Per-shape operators (numpy, float64, cached by content):

* WKS (``dfmjax.descriptors``, pyFM's energy grid) from ``k_descr`` eigenpairs,
  every column L2-normalised with the mass, projected ``A = Phi^T M F``.
* ``D_i = Phi^T M diag(f_i) Phi``.
* ``O_i = Phi^T W_i Phi``, with ``W_i`` the matrix of ``g -> <n x grad f_i, grad g>``
  integrated over the one-ring (a third of each face to each of its vertices):
  on a face ``(v0, v1, v2)`` with outward orientation the integral is
  ``sum_j g_j <n x grad f, n x e_j> / 2 = sum_j g_j (grad f . e_j) / 2`` where
  ``e_j`` is the edge opposite ``v_j`` in the face's cyclic order, and for a
  piecewise-linear ``f`` that is ``(f_{j+2} - f_{j+1}) / 2`` exactly. So the
  operator needs only the faces' orientation; it equals pyFM's
  ``Phi^T A diag(1/A) W Phi`` built from face normals and gradients (checked in
  the tests). Reversing the face orientation negates every ``O_i``: this is what
  tells a map from its mirror image.

ZoomOut (:func:`dfmjax.zoomout.zoomout`, 30 -> 100, step 1, mass-weighted refit)
refines each map. Vertex counts are padded to buckets so that FAUST_r's
5,000-5,002-vertex shapes share one compilation.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Dict, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.batching import bucket
from dfmjax.cache import cached_arrays, content_key
from dfmjax.descriptors import wks_from_eig
from dfmjax.mesh import Mesh
from dfmjax.pointmaps import p2p_from_fmap
from dfmjax.zoomout import zoomout

__all__ = [
    "AxiomaticConfig",
    "ShapeOperators",
    "AxiomaticShape",
    "orientation_operators",
    "multiplication_operators",
    "shape_operators",
    "resolvent_mask",
    "energy_weights",
    "fmap_energy",
    "solve_energy",
    "fmap_from_operators",
    "prepare_shape",
    "axiomatic_maps",
    "ORIENTATIONS",
]

ORIENTATIONS = ("preserving", "reversing", None)


@dataclasses.dataclass(frozen=True)
class AxiomaticConfig:
    """Settings of the axiomatic pipeline (defaults: pyFM 1.3's ``fit`` plus an orientation weight).

    Attributes:
      k: functional-map size (paper: 30).
      n_descr: WKS energies; ``descr_step`` keeps every n-th of them.
      k_descr: eigenpairs used to compute the WKS (pyFM default 128).
      w_descr, w_lap, w_dcomm, w_orient: relative weights of the four terms.
      lap_mask: ``"resolvent"`` (Ren et al. 2019, pyFM's default, ``gamma``) or ``"squared"``.
      maxiter, tol: L-BFGS iteration cap and gradient-norm tolerance.
      closed_form: when the commutativity terms are off (the plain WKS map), use the
        energy's exact row-by-row minimiser instead of L-BFGS (same minimum; L-BFGS
        needs > 1,000 iterations there, the descriptor Gram matrix being ill-conditioned).
      k_refine, zoomout_step: ZoomOut's final size and increment (0: no refinement).
      quantum: vertex counts are padded to multiples of this (fewer compilations).
    """

    k: int = 30
    n_descr: int = 100
    descr_step: int = 1
    k_descr: int = 128
    w_descr: float = 1e-1
    w_lap: float = 1e-3
    w_dcomm: float = 1.0
    w_orient: float = 1.0
    lap_mask: str = "resolvent"
    gamma: float = 0.5
    maxiter: int = 1000
    tol: float = 1e-6
    closed_form: bool = True
    k_refine: int = 100
    zoomout_step: int = 1
    quantum: int = 512

    def descriptor_laplacian_only(self) -> "AxiomaticConfig":
        """The plain WKS map (descriptor + Laplacian terms), the initial map of the paper's ZoomOut row."""
        return dataclasses.replace(self, w_dcomm=0.0, w_orient=0.0)

    def to_dict(self) -> Dict:
        return dataclasses.asdict(self)


class ShapeOperators(NamedTuple):
    """Per-shape spectral quantities of the energy (float64 numpy).

    Fields: ``evals (k,)``; ``descr (k, p)`` projected descriptors ``Phi^T M F``;
    ``dcomm (p, k, k)`` multiplication operators; ``orient (p, k, k)`` orientation
    operators; ``sign0`` the sign of the constant eigenvector; ``area`` the total
    mass of the basis.
    """

    evals: np.ndarray
    descr: np.ndarray
    dcomm: np.ndarray
    orient: np.ndarray
    sign0: float
    area: float


# ----------------------------------------------------------------------------------------
# Per-shape operators (numpy)
# ----------------------------------------------------------------------------------------
def _chunks(p: int, size: int):
    for s in range(0, p, size):
        yield slice(s, min(p, s + size))


def orientation_operators(faces: np.ndarray, evecs: np.ndarray, descr: np.ndarray, chunk: int = 16) -> np.ndarray:
    """Orientation operators ``O_i = Phi^T W_i Phi`` ``(p, k, k) float64`` (module docstring).

    ``(W_i g)(v) = sum_{faces T at v} 1/3 int_T <n x grad f_i, grad g>``, so
    ``O_i[r, c] = int <n x grad f_i, grad phi_c> (phi_r averaged per face)``.

    Args:
      faces: ``(m, 3) int`` outward-oriented triangles.
      evecs: ``(n, k)`` eigenvectors.
      descr: ``(n, p)`` per-vertex functions ``f_i``.
      chunk: descriptors processed at once (memory ``m * chunk * k``).
    """
    f = np.asarray(faces, dtype=np.int64)
    phi = np.asarray(evecs, dtype=np.float64)
    F = np.asarray(descr, dtype=np.float64)
    n, k = phi.shape
    p = F.shape[1]
    phi_sum = phi[f[:, 0]] + phi[f[:, 1]] + phi[f[:, 2]]  # (m, k)
    out = np.zeros((p, k, k))
    for sl in _chunks(p, chunk):
        Fc = F[:, sl]
        pc = Fc.shape[1]
        acc = np.zeros((k, pc * k))
        for j in range(3):
            # (1/3) * (f_{j+2} - f_{j+1}) / 2 on every face, for every descriptor of the chunk.
            s = (Fc[f[:, (j + 2) % 3]] - Fc[f[:, (j + 1) % 3]]) / 6.0  # (m, pc)
            acc += phi_sum.T @ (s[:, :, None] * phi[f[:, j]][:, None, :]).reshape(len(f), pc * k)
        out[sl] = acc.reshape(k, pc, k).transpose(1, 0, 2)
    return out


def multiplication_operators(evecs: np.ndarray, mass: np.ndarray, descr: np.ndarray, chunk: int = 16) -> np.ndarray:
    """Descriptor multiplication operators ``D_i = Phi^T M diag(f_i) Phi`` ``(p, k, k) float64``."""
    phi = np.asarray(evecs, dtype=np.float64)
    F = np.asarray(descr, dtype=np.float64)
    n, k = phi.shape
    p = F.shape[1]
    pm = phi * np.asarray(mass, dtype=np.float64)[:, None]
    out = np.zeros((p, k, k))
    for sl in _chunks(p, chunk):
        Fc = F[:, sl]
        pc = Fc.shape[1]
        out[sl] = (pm.T @ (Fc[:, :, None] * phi[:, None, :]).reshape(n, pc * k)).reshape(k, pc, k).transpose(1, 0, 2)
    return out


def _normalised_wks(basis, cfg: AxiomaticConfig) -> np.ndarray:
    if basis.evecs.shape[1] < cfg.k_descr:
        raise ValueError(f"the basis has {basis.evecs.shape[1]} eigenpairs; k_descr={cfg.k_descr} needed")
    F = wks_from_eig(basis.evals[: cfg.k_descr], basis.evecs[:, : cfg.k_descr], cfg.n_descr)[:, :: cfg.descr_step]
    norms = np.sqrt(np.einsum("np,n,np->p", F, basis.mass, F))
    return F / norms[None, :]


def shape_operators(mesh: Mesh, basis, cfg: AxiomaticConfig = AxiomaticConfig(), use_cache: bool = True) -> ShapeOperators:
    """Descriptors and operators of one shape for the energy, cached by content.

    Args:
      mesh: the mesh whose faces (orientation) the orientation operators use; its
        scale is irrelevant (the operators are scale-free given the basis).
      basis: its :class:`dfmjax.spectral.Basis` (any scale, e.g.
        ``ShapeDataset.basis(name, k)`` on the unit-area mesh) with at least
        ``max(k, k_descr)`` eigenpairs.
    """
    if basis.evecs.shape[0] != mesh.n_vertices:
        raise ValueError(f"basis has {basis.evecs.shape[0]} rows, mesh {mesh.n_vertices} vertices")
    k = cfg.k
    key = content_key(
        np.asarray(mesh.faces), np.asarray(basis.evecs[:, : max(k, cfg.k_descr)]), np.asarray(basis.evals[: cfg.k_descr]),
        k=k, n_descr=cfg.n_descr, step=cfg.descr_step, k_descr=cfg.k_descr, v=1,
    )

    def compute():
        F = _normalised_wks(basis, cfg)
        phi = np.asarray(basis.evecs[:, :k], dtype=np.float64)
        return {
            "descr": phi.T @ (basis.mass[:, None] * F),
            "dcomm": multiplication_operators(phi, basis.mass, F),
            "orient": orientation_operators(mesh.faces, phi, F),
        }

    out = cached_arrays("axiomatic_ops", key, compute, use_cache)
    return ShapeOperators(
        evals=np.asarray(basis.evals[:k], np.float64),
        descr=out["descr"],
        dcomm=out["dcomm"],
        orient=out["orient"],
        sign0=float(np.sign(basis.evecs[0, 0]) or 1.0),
        area=float(np.sum(basis.mass)),
    )


# ----------------------------------------------------------------------------------------
# Weights (numpy)
# ----------------------------------------------------------------------------------------
def resolvent_mask(evals_src: np.ndarray, evals_tgt: np.ndarray, gamma: float = 0.5) -> np.ndarray:
    """Ren et al. 2019's bounded Laplacian-commutativity mask ``(k_tgt, k_src)``.

    Both spectra are divided by their common maximum; each eigenvalue ``l`` is
    mapped to the complex number ``1 / (l^gamma - i)`` and the mask is the squared
    modulus of the difference, ``M_ij = |r(mu_tgt_i) - r(mu_src_j)|^2``.
    """
    ev_s = np.abs(np.asarray(evals_src, np.float64))
    ev_t = np.abs(np.asarray(evals_tgt, np.float64))
    scale = max(ev_s.max(), ev_t.max())

    def r(ev):
        g = (ev / scale) ** gamma
        return g / (g**2 + 1), 1 / (g**2 + 1)

    (re_s, im_s), (re_t, im_t) = r(ev_s), r(ev_t)
    return (re_t[:, None] - re_s[None, :]) ** 2 + (im_t[:, None] - im_s[None, :]) ** 2


def _lap_mask(ops_src: ShapeOperators, ops_tgt: ShapeOperators, cfg: AxiomaticConfig) -> np.ndarray:
    if cfg.lap_mask == "resolvent":
        return resolvent_mask(ops_src.evals, ops_tgt.evals, cfg.gamma)
    if cfg.lap_mask == "squared":
        return (ops_tgt.evals[:, None] - ops_src.evals[None, :]) ** 2
    raise ValueError(f"unknown lap_mask {cfg.lap_mask!r}: 'resolvent' or 'squared'")


def _effective_p(*descrs: np.ndarray) -> float:
    vals = []
    for F in descrs:
        g = F[1:].T @ F[1:]
        d = np.sum(g**2)
        vals.append(np.trace(g) ** 2 / d if d > 0 else 1.0)
    return float(np.mean(vals))


def energy_weights(
    ops_src: ShapeOperators, ops_tgt: ShapeOperators, cfg: AxiomaticConfig, orientation: Optional[str], mask: np.ndarray
) -> np.ndarray:
    """``(4,)`` term weights ``w / sum(w) / tau`` (descr, lap, dcomm, orient), as pyFM's ``canonical_taus``.

    ``tau`` makes each term comparable: descriptor ``m/k_s ||A[1:]||^2 / p_eff``;
    Laplacian ``m/(k_s k_t) sum M``; descriptor commutativity
    ``m/(k_s k_t) sum_i (k_t||D^s_i||^2 + k_s||D^t_i||^2 - 2 tr D^s_i tr D^t_i) / p_eff``;
    orientation the same without the trace term; ``m = min(k_s, k_t)``,
    ``p_eff = (tr G)^2/||G||^2`` with ``G = A[1:]^T A[1:]`` averaged over both shapes.
    A degenerate normaliser is 1.
    """
    w = np.array([cfg.w_descr, cfg.w_lap, cfg.w_dcomm, cfg.w_orient if orientation is not None else 0.0], np.float64)
    if w.sum() <= 0:
        raise ValueError("at least one weight must be positive")
    w = w / w.sum()
    A, B = ops_src.descr, ops_tgt.descr
    k_s, k_t = A.shape[0], B.shape[0]
    m = min(k_s, k_t)
    p_eff = max(_effective_p(A, B), 1e-12)

    def guard(x):
        return x if x > 0 else 1.0

    def op_tau(o_s, o_t, skew):
        pos = k_t * np.sum(o_s**2) + k_s * np.sum(o_t**2)
        tot = pos if skew else pos - 2 * np.sum(np.trace(o_s, axis1=1, axis2=2) * np.trace(o_t, axis1=1, axis2=2))
        tot = max(tot, 0.0)
        return 1.0 if tot <= 1e-12 * pos else tot * m / (k_s * k_t) / p_eff

    tau = np.array([
        guard(m * np.sum(A[1:] ** 2) / k_s / p_eff),
        guard(m * np.sum(mask) / (k_s * k_t)),
        op_tau(ops_src.dcomm, ops_tgt.dcomm, False) if w[2] > 0 else 1.0,
        op_tau(ops_src.orient, ops_tgt.orient, True) if w[3] > 0 else 1.0,
    ])
    return w / tau


# ----------------------------------------------------------------------------------------
# The energy and its solve (JAX)
# ----------------------------------------------------------------------------------------
def fmap_energy(C, A, B, D_src, D_tgt, O_src, O_tgt, mask, weights):
    """The energy ``E(C)`` (module docstring), a scalar; differentiable, jit-able.

    Args:
      C: ``(k_t, k_s)`` functional map src -> tgt.
      A: ``(k_s, p)``; B: ``(k_t, p)`` projected descriptors.
      D_src, O_src: ``(q, k_s, k_s)``; D_tgt, O_tgt: ``(q, k_t, k_t)``. ``O_tgt`` already
        carries the orientation sign (negated for an orientation-reversing map).
      mask: ``(k_t, k_s)`` Laplacian mask.
      weights: ``(4,)`` term weights (descr, lap, dcomm, orient).
    """
    e_descr = 0.5 * jnp.sum(jnp.square(C @ A - B))
    e_lap = 0.5 * jnp.sum(jnp.square(C) * mask)
    e_dcomm = 0.5 * jnp.sum(jnp.square(jnp.einsum("ij,qjk->qik", C, D_src) - jnp.einsum("qij,jk->qik", D_tgt, C)))
    e_orient = 0.5 * jnp.sum(jnp.square(jnp.einsum("ij,qjk->qik", C, O_src) - jnp.einsum("qij,jk->qik", O_tgt, C)))
    return weights[0] * e_descr + weights[1] * e_lap + weights[2] * e_dcomm + weights[3] * e_orient


def _energy_free(X, c0, *args):
    C = jnp.concatenate([c0[:, None], X], axis=1)
    return fmap_energy(C, *args)


@functools.partial(jax.jit, static_argnames=("maxiter", "tol"))
def solve_energy(X0, c0, A, B, D_src, D_tgt, O_src, O_tgt, mask, weights, maxiter: int = 1000, tol: float = 1e-6):
    """Minimise :func:`fmap_energy` over ``C = [c0, X]`` with L-BFGS (jaxopt), jit-compiled.

    Args:
      X0: ``(k_t, k_s - 1)`` initial free columns. c0: ``(k_t,)`` fixed first column.
      (the rest as :func:`fmap_energy`)

    Returns:
      ``(C (k_t, k_s), iterations, final energy, final gradient norm)``.
    """
    import jaxopt

    solver = jaxopt.LBFGS(fun=_energy_free, maxiter=maxiter, tol=tol)
    res = solver.run(X0, c0, A, B, D_src, D_tgt, O_src, O_tgt, mask, weights)
    C = jnp.concatenate([c0[:, None], res.params], axis=1)
    return C, res.state.iter_num, res.state.value, res.state.error


def _energy_args(ops_src: ShapeOperators, ops_tgt: ShapeOperators, orientation: Optional[str], cfg: AxiomaticConfig):
    """float32 arguments of :func:`fmap_energy` (after ``C``) and the fixed first column ``c0``."""
    if orientation not in ORIENTATIONS:
        raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {orientation!r}")
    mask = _lap_mask(ops_src, ops_tgt, cfg)
    weights = energy_weights(ops_src, ops_tgt, cfg, orientation, mask)
    sign = -1.0 if orientation == "reversing" else 1.0
    k_t, k_s = ops_tgt.descr.shape[0], ops_src.descr.shape[0]
    c0 = np.zeros(k_t)
    c0[0] = ops_src.sign0 * ops_tgt.sign0 * np.sqrt(ops_tgt.area / ops_src.area)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    args = (
        f32(ops_src.descr), f32(ops_tgt.descr), f32(ops_src.dcomm), f32(ops_tgt.dcomm),
        f32(ops_src.orient), f32(sign * ops_tgt.orient), f32(mask), f32(weights),
    )
    return args, f32(c0), (k_t, k_s), (mask, weights, c0)


def fmap_from_operators(
    ops_src: ShapeOperators, ops_tgt: ShapeOperators, orientation: Optional[str] = "preserving",
    cfg: AxiomaticConfig = AxiomaticConfig(), return_info: bool = False,
):
    """The axiomatic functional map ``C_src->tgt`` ``(k, k) float32`` from two shapes' operators.

    Args:
      orientation: ``"preserving"`` (a direct map), ``"reversing"`` (a symmetric map or
        a self-symmetry) or ``None`` (no orientation term).
      return_info: also return ``{"iterations", "energy", "grad_norm", "energy_init"}``.
    """
    args, c0, (k_t, k_s), (mask64, weights64, c0_64) = _energy_args(ops_src, ops_tgt, orientation, cfg)
    X0 = jnp.zeros((k_t, k_s - 1), jnp.float32)
    quadratic_only = cfg.w_dcomm == 0 and (orientation is None or cfg.w_orient == 0)
    if quadratic_only and cfg.closed_form:
        C = _closed_form(ops_src.descr, ops_tgt.descr, mask64, weights64, c0_64)
        it, method = 0, "closed_form"
    else:
        C, it, _, _ = solve_energy(X0, c0, *args, maxiter=int(cfg.maxiter), tol=float(cfg.tol))
        C, method = np.asarray(C), "lbfgs"
    C = np.asarray(C, np.float32)
    if not return_info:
        return C
    Cj = jnp.asarray(C)
    val, grad = jax.value_and_grad(_energy_free)(Cj[:, 1:], c0, *args)
    e0 = float(_energy_free(X0, c0, *args))
    return C, {"method": method, "iterations": int(it), "energy": float(val),
               "grad_norm": float(jnp.linalg.norm(grad)), "energy_init": e0}


def _closed_form(A, B, mask, weights, c0):
    """Exact minimiser of the descriptor + Laplacian energy (no commutativity terms), float64.

    It decouples over the rows ``i`` of ``C``: with the first column fixed to ``c0``,
    ``(w_d A_1 A_1^T + w_l diag(M_i[1:])) c_i[1:] = w_d A_1 (b_i - c0_i A_0)``, where
    ``A_0``/``A_1`` are the first/other rows of ``A``. Returns ``C (k_t, k_s)``.
    """
    wd, wl = float(weights[0]), float(weights[1])
    A0, A1 = A[0], A[1:]
    gram = wd * (A1 @ A1.T)  # (k_s-1, k_s-1)
    systems = gram[None] + wl * mask[:, 1:, None] * np.eye(A1.shape[0])[None]
    rhs = wd * (B - c0[:, None] * A0[None, :]) @ A1.T  # (k_t, k_s-1)
    X = np.linalg.solve(systems, rhs[:, :, None])[:, :, 0]
    return np.concatenate([c0[:, None], X], axis=1)


# ----------------------------------------------------------------------------------------
# Point maps, raw and refined
# ----------------------------------------------------------------------------------------
class AxiomaticShape(NamedTuple):
    """A shape ready for the axiomatic pipeline: operators and a padded float32 basis.

    ``evecs (N_pad, K)`` (``K >= k_refine``), ``mass (N_pad,)``, ``mask (N_pad,)`` are
    zero on the padding; ``n`` is the true vertex count.
    """

    name: str
    n: int
    ops: ShapeOperators
    evecs: np.ndarray
    mass: np.ndarray
    mask: np.ndarray


def prepare_shape(mesh: Mesh, basis, cfg: AxiomaticConfig = AxiomaticConfig(), use_cache: bool = True) -> AxiomaticShape:
    """Operators (cached) and the padded basis of one shape; ``basis`` needs
    ``max(k, k_descr, k_refine)`` eigenpairs."""
    K = max(cfg.k, cfg.k_refine)
    if basis.evecs.shape[1] < K:
        raise ValueError(f"basis has {basis.evecs.shape[1]} eigenpairs; {K} needed")
    ops = shape_operators(mesh, basis, cfg, use_cache)
    n = mesh.n_vertices
    n_pad = bucket(n, cfg.quantum)
    evecs = np.zeros((n_pad, K), np.float32)
    evecs[:n] = basis.evecs[:, :K]
    mass = np.zeros(n_pad, np.float32)
    mass[:n] = basis.mass
    mask = np.zeros(n_pad, np.float32)
    mask[:n] = 1
    return AxiomaticShape(mesh.name, n, ops, evecs, mass, mask)


def _point_maps(C_ba, b: AxiomaticShape, a: AxiomaticShape, cfg: AxiomaticConfig, refine: bool):
    """``(raw p2p_ab, refined p2p_ab or None)`` (length n_a) from ``C_ba``."""
    C_ba = jnp.asarray(C_ba, jnp.float32)
    raw = np.asarray(p2p_from_fmap(C_ba, b.evecs, a.evecs, mask_a=b.mask))[: a.n].astype(np.int64)
    ref = None
    if refine and cfg.k_refine > cfg.k:
        _, p = zoomout(C_ba, b.evecs, a.evecs, k_end=cfg.k_refine, step=cfg.zoomout_step, mass_b=a.mass,
                       mask_a=b.mask, mask_b=a.mask)
        ref = np.asarray(p)[: a.n].astype(np.int64)
    return raw, ref


#: map kind -> (orientation of the solve, whether the target is the shape itself)
_KINDS = {"direct": ("preserving", False), "symmetric": ("reversing", False), "self_symmetry": ("reversing", True)}


def axiomatic_maps(
    a: AxiomaticShape, b: Optional[AxiomaticShape], cfg: AxiomaticConfig = AxiomaticConfig(),
    kinds: Sequence[str] = ("direct", "symmetric"), refine: bool = True, orientation_term: bool = True,
) -> Dict[str, Dict]:
    """Axiomatic point maps from a (raw and ZoomOut-refined).

    Args:
      a, b: prepared shapes (:func:`prepare_shape`); ``b`` may be None when only
        ``"self_symmetry"`` is asked for.
      kinds: any of ``"direct"`` (a -> b, orientation-preserving), ``"symmetric"``
        (a -> b, orientation-reversing), ``"self_symmetry"`` (a -> a, reversing).
      orientation_term: False gives the plain WKS map (descriptor + Laplacian terms
        only: ``cfg.descriptor_laplacian_only()``); then only ``"direct"`` is meaningful
        (a reversing map cannot be told from a direct one without the orientation term).

    Returns:
      ``kind -> {"raw": p2p (n_a,) int64, "zoomout": p2p or None, "fmap": C (k, k),
      "time_s": seconds, "solve": solver info}``; every p2p sends a's vertices to
      the target's (b, or a for ``self_symmetry``). The solve is done from the
      target to a (``C_target->a``), the direction that gives a point map a -> target.
    """
    if not orientation_term:
        cfg = cfg.descriptor_laplacian_only()
    out = {}
    for kind in kinds:
        if kind not in _KINDS:
            raise ValueError(f"unknown kind {kind!r}: expected one of {tuple(_KINDS)}")
        orient, self_map = _KINDS[kind]
        if not orientation_term:
            if kind != "direct":
                raise ValueError("without the orientation term only the 'direct' map is defined")
            orient = None
        tgt = a if self_map else b
        if tgt is None:
            raise ValueError(f"kind {kind!r} needs a second shape")
        t0 = time.perf_counter()
        C, info = fmap_from_operators(tgt.ops, a.ops, orient, cfg, return_info=True)  # C_target->a
        t1 = time.perf_counter()
        raw, ref = _point_maps(C, tgt, a, cfg, refine)
        t2 = time.perf_counter()
        info = dict(info, solve_s=t1 - t0, pointmap_s=t2 - t1)
        out[kind] = {"raw": raw, "zoomout": ref, "fmap": C, "time_s": t2 - t0, "solve": info}
    return out
