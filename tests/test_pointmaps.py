"""Tests of dfmjax.pointmaps: chunked exact nearest neighbours, C <-> point map."""

import jax.numpy as jnp
import numpy as np
import pytest

from dfmjax import pointmaps


@pytest.fixture(scope="module")
def rng():
    return np.random.default_rng(7)


def _brute(x, y, x_mask=None):
    """Reference: full float64 squared-distance matrix and argmin."""
    d = ((y[:, None, :].astype(np.float64) - x[None, :, :].astype(np.float64)) ** 2).sum(-1)
    if x_mask is not None:
        d[:, x_mask == 0] = np.inf
    return d


def test_chunked_nn_equals_brute_force(rng):
    n, m, d = 300, 211, 9  # m not a multiple of the chunk
    x = rng.standard_normal((n, d)).astype(np.float32)
    y = rng.standard_normal((m, d)).astype(np.float32)
    dist = _brute(x, y)
    ref = dist.argmin(1)
    for chunk in (16, 64, 1000):
        got = np.asarray(pointmaps.nn_query(jnp.asarray(x), jnp.asarray(y), chunk=chunk))
        assert got.shape == (m,) and got.dtype == np.int32
        # Exact up to float32 near-ties: the chosen point is (within rounding) as close as the best.
        picked = dist[np.arange(m), got]
        assert np.all(picked <= dist.min(1) + 1e-4 * (1 + dist.min(1)))
        assert (got == ref).mean() >= 0.995


def test_nn_mask_and_ties(rng):
    n, m, d = 120, 50, 4
    x = rng.standard_normal((n, d)).astype(np.float32)
    mask = (rng.uniform(size=n) > 0.4).astype(np.float32)
    x_garbage = x.copy()
    x_garbage[mask == 0] = np.nan  # padded rows may hold anything
    y = x[rng.integers(0, n, size=m)] + 0.01 * rng.standard_normal((m, d)).astype(np.float32)
    got = np.asarray(pointmaps.nn_query(jnp.asarray(x_garbage), jnp.asarray(y), jnp.asarray(mask), chunk=16))
    assert np.all(mask[got] == 1)
    np.testing.assert_array_equal(got, _brute(x, y, mask).argmin(1))
    # Exact duplicates: the lowest index wins, as numpy.argmin.
    xd = np.vstack([x[:10], x[:10]])
    got = np.asarray(pointmaps.nn_query(jnp.asarray(xd), jnp.asarray(x[:10]), chunk=16))
    np.testing.assert_array_equal(got, np.arange(10))


def test_nn_memory_is_bounded_by_chunk():
    """The compiled 50k x 50k search needs O(chunk * n) temporary memory, not O(n * m)."""
    import jax

    n = m = 50_000
    x = jax.ShapeDtypeStruct((n, 101), jnp.float32)
    compiled = jax.jit(lambda a, b: pointmaps.nn_core(a, b, chunk=256)).lower(x, x).compile()
    stats = compiled.memory_analysis()
    if stats is None:
        pytest.skip("memory analysis unavailable on this backend")
    temp = stats.temp_size_in_bytes
    assert temp < 200e6, temp  # n*m float32 would be 10 GB


def _mesh_like_basis(rng, n=400, k=20):
    """An orthonormal (n, k) 'basis' with a smooth-ish spectrum-free structure."""
    q, _ = np.linalg.qr(rng.standard_normal((n, k)))
    return (q * np.sqrt(n)).astype(np.float32), np.full(n, 1.0 / n, np.float32)


def test_p2p_from_fmap_recovers_permutation_and_matches_pyfm(rng):
    n, k = 400, 20
    phi_a, mass_a = _mesh_like_basis(rng, n, k)
    perm = rng.permutation(n)  # b's vertex y is a's vertex perm[y]
    phi_b, mass_b = phi_a[perm], mass_a[perm]
    C_ab = np.eye(k, dtype=np.float32)
    p2p_ba = np.asarray(pointmaps.p2p_from_fmap(jnp.asarray(C_ab), jnp.asarray(phi_a), jnp.asarray(phi_b)))
    np.testing.assert_array_equal(p2p_ba, perm)
    # Back to a functional map: mass-weighted and least-squares both give identity.
    for mb in (jnp.asarray(mass_b), None):
        C = np.asarray(pointmaps.fmap_from_p2p(jnp.asarray(p2p_ba), jnp.asarray(phi_a), jnp.asarray(phi_b), mb))
        assert C.shape == (k, k)
        np.testing.assert_allclose(C, np.eye(k), atol=1e-4)
    # A generic map: same convention as pyFM (FM_12 (k2, k1), evects1, evects2 -> p2p_21).
    from pyFM.spectral import FM_to_p2p, p2p_to_FM

    C_gen = (np.eye(k) + 0.3 * rng.standard_normal((k, k))).astype(np.float32)
    C_gen = C_gen[:15, :]  # rectangular: k_b = 15, k_a = 20
    ours = np.asarray(pointmaps.p2p_from_fmap(jnp.asarray(C_gen), jnp.asarray(phi_a), jnp.asarray(phi_b)))
    theirs = FM_to_p2p(C_gen.astype(np.float64), phi_a.astype(np.float64), phi_b.astype(np.float64))
    assert (ours == theirs).mean() >= 0.99
    C_ours = np.asarray(pointmaps.fmap_from_p2p(jnp.asarray(ours), jnp.asarray(phi_a), jnp.asarray(phi_b), jnp.asarray(mass_b)))
    C_theirs = p2p_to_FM(ours, phi_a.astype(np.float64), phi_b.astype(np.float64), A2=mass_b.astype(np.float64))
    np.testing.assert_allclose(C_ours, C_theirs, atol=1e-4)
    C_ls = np.asarray(pointmaps.fmap_from_p2p(jnp.asarray(ours), jnp.asarray(phi_a[:, :12]), jnp.asarray(phi_b[:, :9])))
    C_ls_ref = p2p_to_FM(ours, phi_a[:, :12].astype(np.float64), phi_b[:, :9].astype(np.float64))
    np.testing.assert_allclose(C_ls, C_ls_ref, atol=1e-4)


def test_padding_leaves_point_maps_unchanged(rng):
    n_a, n_b, k, pad = 300, 260, 12, 37
    phi_a, _ = _mesh_like_basis(rng, n_a, k)
    phi_b, mass_b = _mesh_like_basis(rng, n_b, k)
    C = (np.eye(k) + 0.2 * rng.standard_normal((k, k))).astype(np.float32)
    ref = np.asarray(pointmaps.p2p_from_fmap(jnp.asarray(C), jnp.asarray(phi_a), jnp.asarray(phi_b)))
    pa = np.vstack([phi_a, 5 * rng.standard_normal((pad, k)).astype(np.float32)])
    pb = np.vstack([phi_b, rng.standard_normal((pad, k)).astype(np.float32)])
    ma = np.r_[np.ones(n_a), np.zeros(pad)].astype(np.float32)
    mb = np.r_[np.ones(n_b), np.zeros(pad)].astype(np.float32)
    got = np.asarray(pointmaps.p2p_from_fmap(jnp.asarray(C), jnp.asarray(pa), jnp.asarray(pb), jnp.asarray(ma)))
    np.testing.assert_array_equal(got[:n_b], ref)
    # fmap_from_p2p ignores padded b vertices (whatever they map to).
    got_p = np.r_[got[:n_b], rng.integers(0, n_a + pad, size=pad)]
    mass_p = np.r_[mass_b, np.ones(pad, np.float32)]
    for mass in (mass_b, None):
        want = pointmaps.fmap_from_p2p(jnp.asarray(ref), jnp.asarray(phi_a), jnp.asarray(phi_b), None if mass is None else jnp.asarray(mass))
        have = pointmaps.fmap_from_p2p(
            jnp.asarray(got_p), jnp.asarray(pa), jnp.asarray(pb), None if mass is None else jnp.asarray(mass_p), jnp.asarray(mb)
        )
        np.testing.assert_allclose(np.asarray(have), np.asarray(want), atol=1e-5)
