"""Tests of dfmjax.fmaps (projection, per-row solve, six maps) and dfmjax.losses."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dfmjax import fmaps, losses
from dfmjax.fmaps import SixMaps

K = 12  # spectral size of the synthetic problems
D = 20  # descriptors per branch


def _evals(rng, k=K, repeats=((3, 4), (7, 8))):
    """Ascending eigenvalues with a few exactly repeated pairs (as on symmetric shapes)."""
    ev = np.sort(rng.uniform(0.0, 50.0, size=k))
    ev[0] = 0.0
    for i, j in repeats:
        ev[j] = ev[i]
    return ev


def _commuting_orthogonal(rng, evals):
    """An orthogonal map commuting with diag(evals): random signs, random rotations on repeated blocks."""
    k = len(evals)
    C = np.diag(rng.choice([-1.0, 1.0], size=k))
    i = 0
    while i < k:
        j = i
        while j + 1 < k and evals[j + 1] == evals[i]:
            j += 1
        if j > i:
            q, _ = np.linalg.qr(rng.standard_normal((j - i + 1, j - i + 1)))
            C[i : j + 1, i : j + 1] = q
        i = j + 1
    return C


def _dense_energy_solution(X, Y, ev_s, ev_t, lam):
    """Minimiser of ||C X - Y||^2 + lam ||C diag(ev_s) - diag(ev_t) C||^2 as ONE dense f64 least squares.

    Unknown: vec(C) in row-major order (c_ij at i * k_s + j). Built from the energy,
    independently of the per-row closed form.
    """
    X = np.asarray(X, np.float64)
    Y = np.asarray(Y, np.float64)
    k_s, d = X.shape
    k_t = Y.shape[0]
    # (C X)_{i,l} = sum_j c_ij X_jl  ->  rows (i, l), columns (i, j).
    data = np.kron(np.eye(k_t), X.T)  # (k_t * d, k_t * k_s)
    # (C Ds - Dt C)_{ij} = c_ij (ev_s_j - ev_t_i)
    reg = np.sqrt(lam) * np.diag((ev_s[None, :] - ev_t[:, None]).ravel())
    A = np.vstack([data, reg])
    b = np.concatenate([Y.ravel(), np.zeros(k_t * k_s)])
    c, *_ = np.linalg.lstsq(A, b, rcond=None)
    return c.reshape(k_t, k_s)


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(1234)


# ---------------------------------------------------------------- projection


def test_spectral_projection_least_squares_and_padding(rng):
    P, k, Dd = 60, 10, 7
    evecs = rng.standard_normal((P, k))
    feats = rng.standard_normal((P, Dd))
    ref, *_ = np.linalg.lstsq(evecs, feats, rcond=None)
    got = np.asarray(fmaps.spectral_projection(jnp.asarray(feats, jnp.float32), jnp.asarray(evecs, jnp.float32)))
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-5)

    # Pad with 25 garbage rows (including non-finite features): no effect.
    pad = 25
    evecs_p = np.vstack([evecs, rng.standard_normal((pad, k)) * 100])
    feats_p = np.vstack([feats, np.full((pad, Dd), np.nan)])
    mask = np.concatenate([np.ones(P), np.zeros(pad)]).astype(np.float32)
    got_p = np.asarray(
        fmaps.spectral_projection(jnp.asarray(feats_p, jnp.float32), jnp.asarray(evecs_p, jnp.float32), jnp.asarray(mask))
    )
    assert np.isfinite(got_p).all()
    np.testing.assert_allclose(got_p, got, rtol=1e-5, atol=1e-5)
    pinv = np.asarray(fmaps.projection_matrix(jnp.asarray(evecs_p, jnp.float32), jnp.asarray(mask)))
    assert pinv.shape == (k, P + pad)
    assert np.all(pinv[:, P:] == 0.0)

    # Masking out real rows = dropping them.
    mask2 = mask.copy()
    mask2[:5] = 0
    ref2, *_ = np.linalg.lstsq(evecs[5:], feats[5:], rcond=None)
    got2 = fmaps.spectral_projection(jnp.asarray(feats_p, jnp.float32), jnp.asarray(evecs_p, jnp.float32), jnp.asarray(mask2))
    np.testing.assert_allclose(np.asarray(got2), ref2, rtol=1e-4, atol=1e-5)


# ---------------------------------------------------------------- solve


def test_solver_recovers_exact_commuting_map(rng):
    ev = _evals(rng)
    C_true = _commuting_orthogonal(rng, ev)
    assert not np.allclose(C_true, np.diag(np.diag(C_true)))  # genuinely non-diagonal
    X = rng.standard_normal((K, 2 * D))
    Y = C_true @ X
    C = fmaps.solve_fmap(jnp.asarray(X, jnp.float32), jnp.asarray(Y, jnp.float32), jnp.asarray(ev), jnp.asarray(ev), 1e-3)
    assert C.shape == (K, K) and C.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(C), C_true, atol=2e-5)


def test_solver_recovers_exact_rectangular_map_without_regulariser(rng):
    k_s, k_t = 9, 7
    C_true = rng.standard_normal((k_t, k_s))
    X = rng.standard_normal((k_s, 30))
    Y = C_true @ X
    C = fmaps.solve_fmap(
        jnp.asarray(X, jnp.float32), jnp.asarray(Y, jnp.float32), jnp.asarray(_evals(rng, k_s, ())), jnp.asarray(_evals(rng, k_t, ())), 0.0
    )
    assert C.shape == (k_t, k_s)
    np.testing.assert_allclose(np.asarray(C), C_true, atol=1e-4)


def test_solver_matches_dense_least_squares(rng):
    k_s, k_t, d, lam = 8, 6, 15, 1e-2
    X = rng.standard_normal((k_s, d))
    Y = rng.standard_normal((k_t, d))
    ev_s = _evals(rng, k_s, ())
    ev_t = _evals(rng, k_t, ())
    ref = _dense_energy_solution(X, Y, ev_s, ev_t, lam)
    # float64 through the same code (x64 only inside this block): 1e-5.
    with jax.enable_x64(True):
        C64 = fmaps.solve_fmap(jnp.asarray(X), jnp.asarray(Y), jnp.asarray(ev_s), jnp.asarray(ev_t), lam)
        assert C64.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(C64), ref, rtol=1e-5, atol=1e-8)
    # float32: float32 tolerance relative to the map's scale.
    C32 = fmaps.solve_fmap(
        jnp.asarray(X, jnp.float32), jnp.asarray(Y, jnp.float32), jnp.asarray(ev_s, jnp.float32), jnp.asarray(ev_t, jnp.float32), lam
    )
    assert np.abs(np.asarray(C32) - ref).max() <= 1e-5 * max(1.0, np.abs(ref).max()) * 10
    # The regulariser matters here (the test would not pass with lam = 0).
    ref0 = _dense_energy_solution(X, Y, ev_s, ev_t, 0.0)
    assert np.abs(ref0 - ref).max() > 1e-2


# ---------------------------------------------------------------- six maps


def _consistent_descriptors(rng, k=K, d=D, noise=0.0):
    """Ground-truth-like spectral descriptors of a pair of isometric symmetric shapes.

    M has a self-symmetry C_M (orthogonal involution commuting with its spectrum),
    N = M mapped by an orthogonal, spectrum-preserving C_D; N's symmetry is
    C_N = C_D C_M C_D^T. Feat1 gives F1 (arbitrary), Feat2 its mirror F2 = C_M F1,
    and the direct map carries descriptors: G = C_D F.
    """
    ev = _evals(rng, k)
    C_D = _commuting_orthogonal(rng, ev)
    C_M = np.diag(rng.choice([-1.0, 1.0], size=k))  # involution commuting with diag(ev)
    C_M[3:5, 3:5] = [[0.0, 1.0], [1.0, 0.0]]  # a swap inside a repeated eigenspace
    F1 = rng.standard_normal((k, d))
    F2 = C_M @ F1
    G1, G2 = C_D @ F1, C_D @ F2
    if noise:
        G1 = G1 + noise * rng.standard_normal(G1.shape)
        G2 = G2 + noise * rng.standard_normal(G2.shape)
    return ev, C_D, C_M, [jnp.asarray(a, jnp.float32) for a in (F1, F2, G1, G2)]


@pytest.fixture(scope="module")
def six_jit():
    return jax.jit(fmaps.six_fmaps)


def test_six_maps_match_ground_truth_and_are_mutually_consistent(rng, six_jit):
    ev, C_D, C_M, (F1, F2, G1, G2) = _consistent_descriptors(rng)
    ev_j = jnp.asarray(ev, jnp.float32)
    S = six_jit(F1, F2, G1, G2, ev_j, ev_j, 1e-3)
    assert isinstance(S, SixMaps)
    S = SixMaps(*[np.asarray(c, np.float64) for c in S])
    C_N = C_D @ C_M @ C_D.T
    tol = dict(atol=5e-5)
    np.testing.assert_allclose(S.direct_mn, C_D, **tol)
    np.testing.assert_allclose(S.direct_nm, C_D.T, **tol)
    np.testing.assert_allclose(S.self_m, C_M, **tol)
    np.testing.assert_allclose(S.self_n, C_N, **tol)
    np.testing.assert_allclose(S.symmetric_mn, C_D @ C_M, **tol)
    # Identities between the six estimated maps themselves:
    np.testing.assert_allclose(S.symmetric_mn, S.direct_mn @ S.self_m, **tol)  # mirror on M, then go to N
    np.testing.assert_allclose(S.symmetric_mn, S.self_n @ S.direct_mn, **tol)  # go to N, then mirror on N
    np.testing.assert_allclose(S.symmetric_nm, S.self_m @ S.direct_nm, **tol)
    np.testing.assert_allclose(S.direct_nm @ S.direct_mn, np.eye(K), **tol)
    np.testing.assert_allclose(S.symmetric_nm @ S.symmetric_mn, np.eye(K), **tol)
    np.testing.assert_allclose(S.self_m @ S.self_m, np.eye(K), **tol)
    # The symmetric map is not the direct one (the test can tell them apart).
    assert np.abs(S.symmetric_mn - S.direct_mn).max() > 0.5


def test_six_maps_follow_the_table(rng, six_jit):
    """Each field equals solve_fmap on the (X, Y) pair of docs/method.md §3, on generic (non-consistent) inputs."""
    ev_m = jnp.asarray(_evals(rng), jnp.float32)
    ev_n = jnp.asarray(_evals(rng), jnp.float32)
    F1, F2, G1, G2 = [jnp.asarray(rng.standard_normal((K, D)), jnp.float32) for _ in range(4)]
    S = six_jit(F1, F2, G1, G2, ev_m, ev_n, 1e-3)
    cat = lambda a, b: jnp.concatenate([a, b], axis=1)  # noqa: E731
    table = {
        "direct_mn": (cat(F1, F2), cat(G1, G2), ev_m, ev_n),
        "direct_nm": (cat(G1, G2), cat(F1, F2), ev_n, ev_m),
        "symmetric_mn": (cat(F1, F2), cat(G2, G1), ev_m, ev_n),
        "symmetric_nm": (cat(G1, G2), cat(F2, F1), ev_n, ev_m),
        "self_m": (cat(F1, F2), cat(F2, F1), ev_m, ev_m),
        "self_n": (cat(G1, G2), cat(G2, G1), ev_n, ev_n),
    }
    for name, (X, Y, es, et) in table.items():
        want = _dense_energy_solution(X, Y, np.asarray(es, np.float64), np.asarray(et, np.float64), 1e-3)
        got = np.asarray(getattr(S, name))
        np.testing.assert_allclose(got, want, atol=5e-4 * max(1.0, np.abs(want).max()), err_msg=name)


def test_six_maps_vmap_over_pairs(rng, six_jit):
    B = 3
    ev_m = np.stack([_evals(rng) for _ in range(B)]).astype(np.float32)
    ev_n = np.stack([_evals(rng) for _ in range(B)]).astype(np.float32)
    F1, F2, G1, G2 = [rng.standard_normal((B, K, D)).astype(np.float32) for _ in range(4)]
    batched = jax.jit(jax.vmap(fmaps.six_fmaps, in_axes=(0, 0, 0, 0, 0, 0, None)), static_argnums=6)(
        F1, F2, G1, G2, ev_m, ev_n, 1e-3
    )
    also = fmaps.batched_six_fmaps(F1, F2, G1, G2, ev_m, ev_n, 1e-3)
    for b in range(B):
        one = six_jit(F1[b], F2[b], G1[b], G2[b], ev_m[b], ev_n[b], 1e-3)
        for f in SixMaps._fields:
            assert getattr(batched, f).shape == (B, K, K)
            np.testing.assert_allclose(np.asarray(getattr(batched, f))[b], np.asarray(getattr(one, f)), atol=1e-5)
            np.testing.assert_allclose(np.asarray(getattr(also, f))[b], np.asarray(getattr(one, f)), atol=1e-5)
    # Batched loss = mean of per-pair losses.
    gt = SixMaps(*[jnp.zeros_like(c) for c in batched])
    per_pair = [float(losses.spectral_loss(SixMaps(*[c[b] for c in batched]), SixMaps(*[c[b] for c in gt]))) for b in range(B)]
    np.testing.assert_allclose(float(losses.batched_spectral_loss(batched, gt)), np.mean(per_pair), rtol=1e-5)


def test_projection_padding_leaves_six_maps_unchanged(rng, six_jit):
    """Descriptors projected from padded point sets give the same maps."""
    P, k = 40, 8
    ev_m = jnp.asarray(_evals(rng, k, ()), jnp.float32)
    ev_n = jnp.asarray(_evals(rng, k, ()), jnp.float32)
    phi_m, phi_n = rng.standard_normal((P, k)), rng.standard_normal((P + 5, k))
    feats = [rng.standard_normal((n, 6)) for n in (P, P, P + 5, P + 5)]

    def maps(pad):
        out = []
        for f, phi in zip(feats, (phi_m, phi_m, phi_n, phi_n)):
            n = len(f)
            fp = np.vstack([f, rng.standard_normal((pad, f.shape[1]))])
            pp = np.vstack([phi, rng.standard_normal((pad, k))])
            mask = np.r_[np.ones(n), np.zeros(pad)]
            out.append(fmaps.spectral_projection(jnp.asarray(fp, jnp.float32), jnp.asarray(pp, jnp.float32), jnp.asarray(mask, jnp.float32)))
        return six_jit(*out, ev_m, ev_n, 1e-3)

    a, b = maps(0), maps(17)
    for f in SixMaps._fields:
        np.testing.assert_allclose(np.asarray(getattr(a, f)), np.asarray(getattr(b, f)), atol=2e-5, err_msg=f)


# ---------------------------------------------------------------- loss + gradients


def test_spectral_loss_value(rng):
    pred = SixMaps(*[jnp.asarray(rng.standard_normal((K, K)), jnp.float32) for _ in range(6)])
    gt = SixMaps(*[jnp.asarray(rng.standard_normal((K, K)), jnp.float32) for _ in range(6)])
    want = sum(np.sum((np.asarray(p, np.float64) - np.asarray(g, np.float64)) ** 2) for p, g in zip(pred, gt))
    np.testing.assert_allclose(float(losses.spectral_loss(pred, gt)), want, rtol=1e-5)
    assert float(losses.spectral_loss(gt, gt)) == 0.0
    with pytest.raises(ValueError):
        losses.spectral_loss(pred._replace(self_m=jnp.zeros((K, K + 1))), gt)


def test_loss_gradient_matches_finite_differences(rng):
    """d loss / d (per-point features) through projection and the six solves, vs central differences (f64)."""
    P, k, Dd = 30, 6, 5
    ev_m = _evals(rng, k, ())
    ev_n = _evals(rng, k, ())
    phi_m, phi_n = rng.standard_normal((P, k)), rng.standard_normal((P, k))
    raw = [rng.standard_normal((P, Dd)) for _ in range(4)]
    gt = SixMaps(*[rng.standard_normal((k, k)) * 0.3 for _ in range(6)])
    with jax.enable_x64(True):
        gt_j = SixMaps(*[jnp.asarray(g) for g in gt])

        def loss(f1, f2, g1, g2):
            F = [fmaps.spectral_projection(f, jnp.asarray(p)) for f, p in zip((f1, f2, g1, g2), (phi_m, phi_m, phi_n, phi_n))]
            return losses.spectral_loss(fmaps.six_fmaps(*F, jnp.asarray(ev_m), jnp.asarray(ev_n), 1e-3), gt_j)

        args = [jnp.asarray(r) for r in raw]
        grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(*args)
        loss = jax.jit(loss)
        g0 = np.asarray(grads[0])
        eps = 1e-6
        for trial in range(3):
            dirs = [jnp.asarray(rng.standard_normal(r.shape)) for r in raw]
            plus = [a + eps * d for a, d in zip(args, dirs)]
            minus = [a - eps * d for a, d in zip(args, dirs)]
            fd = (float(loss(*plus)) - float(loss(*minus))) / (2 * eps)
            an = sum(float(jnp.sum(g * d)) for g, d in zip(grads, dirs))
            assert abs(fd - an) <= 1e-6 * max(1.0, abs(fd)), (trial, fd, an)
        assert max(float(jnp.abs(g).max()) for g in grads) > 1e-3  # gradient is not trivially zero
    # The float32 gradient agrees with the float64 one.
    g32 = jax.jit(jax.grad(
        lambda *fs: losses.spectral_loss(
            fmaps.six_fmaps(
                *[fmaps.spectral_projection(f, jnp.asarray(p, jnp.float32)) for f, p in zip(fs, (phi_m, phi_m, phi_n, phi_n))],
                jnp.asarray(ev_m, jnp.float32),
                jnp.asarray(ev_n, jnp.float32),
                1e-3,
            ),
            SixMaps(*[jnp.asarray(g, jnp.float32) for g in gt]),
        ),
        argnums=0,
    ))(*[jnp.asarray(r, jnp.float32) for r in raw])
    np.testing.assert_allclose(np.asarray(g32), g0, rtol=1e-2, atol=1e-3 * float(np.abs(g0).max()))


# ---------------------------------------------------------------- ridge and precomputed projection


def _collapsed_cases(rng, n=20):
    """Rank-deficient descriptor matrices (collapsed features: a few directions only, any scale)."""
    for _ in range(n):
        r = int(rng.integers(1, 6))
        f = rng.standard_normal((K, r)) @ rng.standard_normal((r, D)) * 10 ** rng.uniform(-3, 3)
        ev = np.r_[0.0, np.sort(rng.uniform(1.0, 300.0, K - 1))]
        yield jnp.asarray(f, jnp.float32), jnp.asarray(ev, jnp.float32), jnp.asarray(ev * rng.uniform(0.9, 1.1), jnp.float32)


def _n_non_finite(six, cases):
    bad = 0
    for f, ev_m, ev_n in cases:
        out = six(f, 0.3 * f, f, 0.3 * f, ev_m, ev_n, 1e-3)
        bad += not all(bool(jnp.isfinite(o).all()) for o in out)
    return bad


def test_ridge_keeps_collapsed_features_finite(monkeypatch):
    """Rows with Delta mu = 0 are unregularised: rank-deficient descriptors gave NaN maps
    without the ridge (checked here too, so the test can fail) and none with it."""
    monkeypatch.setattr(fmaps, "RIDGE", 0.0)
    assert _n_non_finite(jax.jit(lambda *a: fmaps.six_fmaps(*a)), _collapsed_cases(np.random.default_rng(7))) > 0
    monkeypatch.undo()
    assert fmaps.RIDGE > 0
    assert _n_non_finite(jax.jit(lambda *a: fmaps.six_fmaps(*a)), _collapsed_cases(np.random.default_rng(7))) == 0
    # all-zero descriptors and the gradient through a collapsed solve stay finite
    f, ev_m, ev_n = next(_collapsed_cases(np.random.default_rng(3)))
    z = jnp.zeros_like(f)
    assert all(bool(jnp.isfinite(o).all()) for o in fmaps.six_fmaps(z, z, z, z, ev_m, ev_n, 1e-3))
    g = jax.grad(lambda x: sum(jnp.sum(o) for o in fmaps.six_fmaps(x, 0.5 * x, x, x, ev_m, ev_n, 1e-3)))(f)
    assert bool(jnp.isfinite(g).all())


def test_ridge_leaves_full_rank_maps_essentially_unchanged(rng, monkeypatch):
    X = jnp.asarray(rng.standard_normal((K, 2 * D)), jnp.float32)
    Y = jnp.asarray(rng.standard_normal((K, 2 * D)), jnp.float32)
    ev = jnp.asarray(_evals(rng), jnp.float32)
    with_ridge = np.asarray(fmaps.solve_fmap(X, Y, ev, ev, 1e-3))
    monkeypatch.setattr(fmaps, "RIDGE", 0.0)
    without = np.asarray(jax.jit(lambda *a: fmaps.solve_fmap(*a))(X, Y, ev, ev, 1e-3))
    assert np.abs(with_ridge - without).max() <= 1e-4 * np.abs(without).max()


def test_precomputed_pinv_equals_projection(rng):
    from dfmjax.batching import pinv_rows

    P = 57
    ev = rng.standard_normal((P, K))
    mask = (np.arange(P) < 50).astype(np.float32)
    feats = rng.standard_normal((P, D)).astype(np.float32)
    feats[50:] = np.nan  # padded rows never matter
    pinv = pinv_rows(ev, mask)
    assert pinv.shape == (K, P) and pinv.dtype == np.float32 and np.all(pinv[:, 50:] == 0)
    ref = fmaps.spectral_projection(jnp.asarray(feats), jnp.asarray(ev, jnp.float32), jnp.asarray(mask))
    got = fmaps.project_with_pinv(jnp.asarray(feats), jnp.asarray(pinv), jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(got), np.asarray(ref), rtol=1e-4, atol=1e-4)
