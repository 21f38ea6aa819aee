"""Functional maps from spectral descriptors (docs/method.md §3), in JAX.

Conventions (as in pyFM): ``C_ab`` maps functions on shape a to functions on
shape b; it has shape ``(k_b, k_a)`` and acts on spectral coefficient vectors,
``coeffs_b = C_ab @ coeffs_a``. All functions here are pure, float32-friendly,
work under :func:`jax.jit`, are differentiable with :func:`jax.grad` and can be
batched over a leading pair axis with :func:`jax.vmap`.

Pipeline:

1. :func:`spectral_projection` turns per-point descriptors ``F (P, D)`` into
   spectral descriptors ``F_hat (k, D)`` with the pseudo-inverse of the
   eigenvectors restricted to the ``P`` feature points (padded rows masked out).
2. :func:`solve_fmap` solves
   ``argmin_C ||C X - Y||^2 + lam ||C diag(mu_src) - diag(mu_tgt) C||^2``
   row by row: row ``i`` of ``C`` solves the ``k_src x k_src`` system
   ``(X X^T + lam diag_j((mu_tgt_i - mu_src_j)^2)) c_i = X y_i``.
   The ``k_tgt`` systems are solved in one batched call (no Python loop).
3. :func:`six_fmaps` builds the six maps of the method (direct, symmetric and
   self-symmetry, both ways) from ``(F1_hat, F2_hat, G1_hat, G2_hat)``. Maps
   that share a source descriptor matrix and a pair of spectra share their
   linear systems, so only four sets of ``k`` systems are solved for six maps.
"""

from __future__ import annotations

from typing import NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp

__all__ = [
    "projection_matrix",
    "spectral_projection",
    "project_with_pinv",
    "RIDGE",
    "solve_fmap",
    "solve_fmaps_shared",
    "spd_solve",
    "SixMaps",
    "six_fmaps",
    "batched_six_fmaps",
]


def projection_matrix(evecs: jax.Array, mask: Optional[jax.Array] = None, rtol: float = 1e-6) -> jax.Array:
    """The pseudo-inverse of the masked eigenvector matrix, ``(k, P)``.

    Args:
      evecs: ``(P, k)`` float eigenvectors restricted to the ``P`` feature points.
      mask: ``(P,)`` float, 1 for a real point, 0 for padding (default: all real).
      rtol: singular values below ``rtol * s_max`` are treated as zero. Fixed
        (not scaled by ``P`` as in :func:`jnp.linalg.pinv`) so that padding does
        not change the cut-off.

    Returns:
      ``(k, P)`` matrix ``Pinv`` with ``Pinv @ F`` the least-squares spectral
      coefficients of ``F`` on the real rows. Columns of padded points are
      exactly zero.
    """
    # The basis is pre-processing: no gradient flows into it (the SVD's
    # derivative is ill-conditioned at repeated singular values).
    evecs = jax.lax.stop_gradient(jnp.asarray(evecs))
    if mask is None:
        mask = jnp.ones(evecs.shape[0], evecs.dtype)
    mask = jnp.asarray(mask, evecs.dtype)
    keep = mask > 0
    a = jnp.where(keep[:, None], evecs, 0.0)
    u, s, vt = jnp.linalg.svd(a, full_matrices=False)  # u (P, k), s (k,), vt (k, k)
    s_inv = jnp.where(s > rtol * s[0], 1.0 / jnp.where(s > 0, s, 1.0), 0.0)
    pinv = (vt.T * s_inv[None, :]) @ u.T  # (k, P)
    return jnp.where(keep[None, :], pinv, 0.0)


def spectral_projection(feats: jax.Array, evecs: jax.Array, mask: Optional[jax.Array] = None) -> jax.Array:
    """Spectral descriptors ``F_hat = Phi^+ F`` (docs/method.md §3).

    Args:
      feats: ``(P, D)`` float per-point descriptors on the feature points.
      evecs: ``(P, k)`` float eigenvectors restricted to the same points.
      mask: ``(P,)`` float, 1 for a real point, 0 for padding. Padded rows have
        no effect at all (their features may even be non-finite).

    Returns:
      ``(k, D)`` least-squares coefficients ``A`` with ``evecs @ A ~ feats`` on
      the real rows. Differentiable in ``feats``; ``evecs`` is treated as a
      constant (``stop_gradient``).
    """
    feats = jnp.asarray(feats)
    pinv = projection_matrix(evecs, mask)
    if mask is not None:
        feats = jnp.where(jnp.asarray(mask)[:, None] > 0, feats, 0.0)
    return pinv @ feats


def project_with_pinv(feats: jax.Array, pinv: jax.Array, mask: Optional[jax.Array] = None) -> jax.Array:
    """:func:`spectral_projection` with the pseudo-inverse already computed, ``(k, D)``.

    Args:
      feats: ``(P, D)`` per-point descriptors.
      pinv: ``(k, P)`` :func:`projection_matrix` of the shape's eigenvector rows
        (precomputed once per shape: :func:`dfmjax.batching.shape_record`).
      mask: ``(P,)``; padded rows have no effect (even non-finite ones).
    """
    feats = jnp.asarray(feats)
    if mask is not None:
        feats = jnp.where(jnp.asarray(mask)[:, None] > 0, feats, 0.0)
    return jax.lax.stop_gradient(jnp.asarray(pinv, feats.dtype)) @ feats


#: Ridge of the per-row systems, in units of the dtype's machine epsilon times the Gram
#: matrix's mean eigenvalue: ``RIDGE * eps * trace(X X^T) / k_src`` (plus a tiny absolute
#: floor) is added to the diagonal, so that rows with ``mu_tgt_i = mu_src_j`` (row 0 of
#: every map, the diagonal of the self maps) stay solvable when the descriptors are
#: rank-deficient (collapsed features) instead of turning into NaN. float32: about 1e-6 of
#: the mean eigenvalue, a relative change of the learned FAUST_r maps of ~4e-5 (below the
#: float32 solve's own error at their conditioning, ~7e3); float64: ~1e-15.
RIDGE = 10.0


@jax.custom_vjp
def spd_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """Batched solve ``a x = b`` for symmetric positive definite ``a (..., n, n)``, ``b (..., n, r)``.

    Cholesky forward; the backward pass reuses the factor (``b_bar = a^-1 x_bar``,
    ``a_bar = -b_bar x^T``) instead of differentiating through the factorisation.
    """
    return _spd_solve_fwd(a, b)[0]


def _spd_solve_fwd(a, b):
    chol = jnp.linalg.cholesky(a)
    x = jax.scipy.linalg.cho_solve((chol, True), b)
    return x, (chol, x)


def _spd_solve_bwd(res, x_bar):
    chol, x = res
    b_bar = jax.scipy.linalg.cho_solve((chol, True), x_bar)
    a_bar = -jnp.einsum("...ir,...jr->...ij", b_bar, x)
    return a_bar, b_bar


spd_solve.defvjp(_spd_solve_fwd, _spd_solve_bwd)


def _delta_sq(evals_src: jax.Array, evals_tgt: jax.Array) -> jax.Array:
    """``(k_tgt, k_src)`` matrix of ``(mu_tgt_i - mu_src_j)^2``."""
    return jnp.square(evals_tgt[:, None] - evals_src[None, :])


def solve_fmaps_shared(
    X: jax.Array,
    Ys: Sequence[jax.Array],
    evals_src: jax.Array,
    evals_tgt: jax.Array,
    lam: float = 1e-3,
    method: str = "cholesky",
) -> Tuple[jax.Array, ...]:
    """Several regularised maps sharing ``X`` and both spectra, in one batched solve.

    Each returned ``C`` minimises ``||C X - Y||^2 + lam ||C diag(mu_src) - diag(mu_tgt) C||^2``
    (plus the tiny relative ridge :data:`RIDGE` that keeps rank-deficient rows solvable)
    for its own ``Y``; the ``k_tgt`` row systems are the same for all ``Y`` (they depend
    on ``X`` and the spectra only) and are solved once with several right-hand sides.

    Args:
      X: ``(k_src, d)`` source spectral descriptors.
      Ys: sequence of ``(k_tgt, d)`` target spectral descriptors.
      evals_src: ``(k_src,)`` source eigenvalues. evals_tgt: ``(k_tgt,)``.
      lam: weight of the Laplacian-commutativity term.
      method: ``"cholesky"`` (default; the row systems are symmetric positive
        definite when ``X`` has full row rank, i.e. ``d >= k_src`` generic
        descriptors) or ``"lu"`` (pivoted LU, also for semi-definite corner cases).

    Returns:
      a tuple of ``(k_tgt, k_src)`` maps, one per ``Y``.
    """
    X = jnp.asarray(X)
    Y = jnp.stack([jnp.asarray(y) for y in Ys], axis=0)  # (r, k_tgt, d)
    k_src = X.shape[0]
    gram = X @ X.T  # (k_src, k_src)
    rhs = jnp.einsum("rid,jd->irj", Y, X)  # (k_tgt, r, k_src): X y_i for each Y
    reg = lam * _delta_sq(jnp.asarray(evals_src, X.dtype), jnp.asarray(evals_tgt, X.dtype))  # (k_tgt, k_src)
    eye = jnp.eye(k_src, dtype=X.dtype)
    # ridge relative to the Gram matrix's mean eigenvalue (a constant for the gradient)
    fi = jnp.finfo(X.dtype)
    ridge = jax.lax.stop_gradient(RIDGE * fi.eps * jnp.trace(gram) / k_src + fi.tiny * 1e4)
    systems = gram[None, :, :] + (reg[:, None, :] + ridge) * eye[None, :, :]  # (k_tgt, k_src, k_src)
    b = jnp.swapaxes(rhs, 1, 2)  # (k_tgt, k_src, r): the r right-hand sides are columns
    if method == "cholesky":
        # The systems are symmetric positive definite whenever X has full row
        # rank (X X^T > 0) or lam > 0 with distinct spectra; Cholesky is ~2.5x
        # faster than LU for these batched small solves on CPU.
        sol = spd_solve(systems, b)
    elif method == "lu":
        sol = jnp.linalg.solve(systems, b)
    else:
        raise ValueError(f"unknown method {method!r}: 'cholesky' or 'lu'")
    return tuple(sol[:, :, j] for j in range(Y.shape[0]))


def solve_fmap(
    X: jax.Array, Y: jax.Array, evals_src: jax.Array, evals_tgt: jax.Array, lam: float = 1e-3, method: str = "cholesky"
) -> jax.Array:
    """The regularised functional map from X's shape to Y's shape (docs/method.md §3).

    ``C = argmin ||C X - Y||_F^2 + lam ||C diag(evals_src) - diag(evals_tgt) C||_F^2``,
    by the per-row closed form (``k_tgt`` independent ``k_src x k_src`` solves, batched).

    Args:
      X: ``(k_src, d)`` spectral descriptors on the source shape.
      Y: ``(k_tgt, d)`` spectral descriptors on the target shape.
      evals_src: ``(k_src,)`` source Laplace-Beltrami eigenvalues.
      evals_tgt: ``(k_tgt,)`` target eigenvalues.
      lam: regulariser weight (default 1e-3).
      method: ``"cholesky"`` or ``"lu"`` (see :func:`solve_fmaps_shared`).

    Returns:
      ``C (k_tgt, k_src)``: maps source functions (coefficients) to target functions.
    """
    return solve_fmaps_shared(X, (Y,), evals_src, evals_tgt, lam, method)[0]


class SixMaps(NamedTuple):
    """The six functional maps of one pair (M, N) (the table of docs/method.md §3).

    Each field is a ``C`` matrix in the ``C_ab`` convention (functions on a to
    functions on b, shape ``(k_b, k_a)``):

    * ``direct_mn``  ``(k_N, k_M)``: direct (orientation-preserving) map, M to N.
    * ``direct_nm``  ``(k_M, k_N)``: direct map, N to M.
    * ``symmetric_mn`` ``(k_N, k_M)``: symmetric (orientation-reversing) map, M to N.
    * ``symmetric_nm`` ``(k_M, k_N)``: symmetric map, N to M.
    * ``self_m`` ``(k_M, k_M)``: self-symmetry of M.
    * ``self_n`` ``(k_N, k_N)``: self-symmetry of N.

    A NamedTuple is a pytree: it passes through ``jit``/``vmap``/``grad`` and a
    batched SixMaps simply has a leading pair axis on every field.
    """

    direct_mn: jax.Array
    direct_nm: jax.Array
    symmetric_mn: jax.Array
    symmetric_nm: jax.Array
    self_m: jax.Array
    self_n: jax.Array


def six_fmaps(
    F1: jax.Array,
    F2: jax.Array,
    G1: jax.Array,
    G2: jax.Array,
    evals_m: jax.Array,
    evals_n: jax.Array,
    lam: float = 1e-3,
    method: str = "cholesky",
) -> SixMaps:
    """The six regularised maps of a pair from its spectral descriptors.

    Args:
      F1, F2: ``(k_M, D)`` spectral descriptors of M from the two branches
        (Feat1(M), Feat2(M) projected with :func:`spectral_projection`).
      G1, G2: ``(k_N, D)`` spectral descriptors of N (Feat1(N), Feat2(N)).
      evals_m: ``(k_M,)``; evals_n: ``(k_N,)`` eigenvalues.
      lam: regulariser weight.
      method: linear solver, ``"cholesky"`` or ``"lu"`` (see :func:`solve_fmaps_shared`).

    Returns:
      :class:`SixMaps` following docs/method.md §3 exactly, with ``(A, B)`` the column-wise
      concatenation: direct_mn: X=(F1,F2), Y=(G1,G2); direct_nm: X=(G1,G2),
      Y=(F1,F2); symmetric_mn: X=(F1,F2), Y=(G2,G1); symmetric_nm: X=(G1,G2),
      Y=(F2,F1); self_m: X=(F1,F2), Y=(F2,F1); self_n: X=(G1,G2), Y=(G2,G1).

    Batched over pairs (leading axis on descriptors and eigenvalues)::

        jax.vmap(six_fmaps, in_axes=(0, 0, 0, 0, 0, 0, None))(F1, F2, G1, G2, ev_m, ev_n, 1e-3)

    (see also :func:`batched_six_fmaps`). Shared systems: direct_mn and
    symmetric_mn (source M, target N) are solved together, as are direct_nm and
    symmetric_nm; the self maps have their own systems.
    """
    xm = jnp.concatenate([F1, F2], axis=1)  # (k_M, 2D)
    xn = jnp.concatenate([G1, G2], axis=1)  # (k_N, 2D)
    xm_swap = jnp.concatenate([F2, F1], axis=1)
    xn_swap = jnp.concatenate([G2, G1], axis=1)
    d_mn, s_mn = solve_fmaps_shared(xm, (xn, xn_swap), evals_m, evals_n, lam, method)
    d_nm, s_nm = solve_fmaps_shared(xn, (xm, xm_swap), evals_n, evals_m, lam, method)
    (c_m,) = solve_fmaps_shared(xm, (xm_swap,), evals_m, evals_m, lam, method)
    (c_n,) = solve_fmaps_shared(xn, (xn_swap,), evals_n, evals_n, lam, method)
    return SixMaps(d_mn, d_nm, s_mn, s_nm, c_m, c_n)


def batched_six_fmaps(F1, F2, G1, G2, evals_m, evals_n, lam: float = 1e-3) -> SixMaps:
    """:func:`six_fmaps` over a leading pair axis ``B`` on all six array arguments."""
    return jax.vmap(six_fmaps, in_axes=(0, 0, 0, 0, 0, 0, None))(F1, F2, G1, G2, evals_m, evals_n, lam)
