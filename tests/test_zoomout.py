"""Tests of dfmjax.zoomout against pyFM's ZoomOut and on padded inputs."""

import os

import jax.numpy as jnp
import numpy as np
import pytest

from dfmjax import zoomout as zo
from dfmjax.mesh import Mesh
from dfmjax.spectral import laplacian_basis

K0, K_END = 10, 26


@pytest.fixture(scope="module")
def pair():
    """A bumpy ellipsoid (642 vertices, no exact symmetries) and a vertex-permuted copy."""
    import trimesh

    rng = np.random.default_rng(3)
    s = trimesh.creation.icosphere(subdivisions=3)
    v = s.vertices * np.array([1.0, 0.8, 0.6])
    v = v * (1.0 + 0.15 * np.sin(3 * v[:, [0]] + 1.0) * np.cos(2 * v[:, [1]]) + 0.1 * v[:, [2]] ** 2)
    basis = laplacian_basis(Mesh(v, s.faces, "bumpy"), K_END, use_cache=False)
    n = len(v)
    perm = rng.permutation(n)  # vertex y of b is vertex perm[y] of a
    phi_a, mass_a = basis.evecs, basis.mass
    phi_b, mass_b = phi_a[perm], mass_a[perm]
    # A noisy initial map a -> b at K0 (ground truth is the identity).
    C0 = np.eye(K0) + 0.12 * rng.standard_normal((K0, K0))
    return dict(phi_a=phi_a, phi_b=phi_b, mass_a=mass_a, mass_b=mass_b, perm=perm, C0=C0, n=n, rng=rng)


def _pyfm(C0, phi_a, phi_b, mass_b):
    import scipy.sparse as sp
    from pyFM.refine.zoomout import zoomout_refine

    A2 = None if mass_b is None else sp.diags(mass_b)
    return zoomout_refine(C0, phi_a, phi_b, nit=K_END - K0, step=1, A2=A2, return_p2p=True)


def test_schedule_and_flops():
    ka, kb = zo.zoomout_schedule(30, 30, 100, 1)
    assert len(ka) == 71 and ka[0] == 30 and ka[-1] == 100 and ka == kb
    ka, kb = zo.zoomout_schedule(20, 30, 100, 3)
    assert ka[-1] == kb[-1] == 100 and len(ka) == 28
    with pytest.raises(ValueError):
        zo.zoomout_schedule(40, 30, 35, 1)
    f = zo.zoomout_flops(5000, 5000, 30, 30, 100, 1)
    assert 2.0e11 < f < 2.6e11  # dominated by 2 n_a n_b k summed over k = 30..100


@pytest.mark.parametrize("use_mass", [True, False])
def test_matches_pyfm_and_recovers_ground_truth(pair, use_mass):
    mass_b = pair["mass_b"] if use_mass else None
    C_ref, p2p_ref = _pyfm(pair["C0"], pair["phi_a"], pair["phi_b"], mass_b)
    C, p2p = zo.zoomout(pair["C0"], pair["phi_a"], pair["phi_b"], k_end=K_END, step=1, mass_b=mass_b, width_quantum=8)
    C, p2p = np.asarray(C), np.asarray(p2p)
    assert C.shape == (K_END, K_END) and p2p.shape == (pair["n"],)
    assert (p2p == p2p_ref).mean() >= 0.99
    np.testing.assert_allclose(C, C_ref, atol=5e-3)
    # ZoomOut fixed the noisy start: the initial point map was poor, the final one is exact.
    from dfmjax.pointmaps import p2p_from_fmap

    p2p0 = np.asarray(p2p_from_fmap(jnp.asarray(pair["C0"], jnp.float32), jnp.asarray(pair["phi_a"]), jnp.asarray(pair["phi_b"])))
    assert (p2p0 == pair["perm"]).mean() < 0.9
    assert (p2p == pair["perm"]).mean() >= 0.99
    np.testing.assert_allclose(np.abs(np.diag(C)), 1.0, atol=0.05)


def test_single_scan_equals_segmented_scans(pair):
    a = zo.zoomout(pair["C0"], pair["phi_a"], pair["phi_b"], k_end=K_END, mass_b=pair["mass_b"], width_quantum=8)
    b = zo.zoomout(pair["C0"], pair["phi_a"], pair["phi_b"], k_end=K_END, mass_b=pair["mass_b"], width_quantum=None)
    assert (np.asarray(a[1]) == np.asarray(b[1])).mean() >= 0.999
    np.testing.assert_allclose(np.asarray(a[0]), np.asarray(b[0]), atol=1e-4)


def test_padding_leaves_zoomout_unchanged(pair):
    rng = pair["rng"]
    n, pad_a, pad_b = pair["n"], 29, 13
    ref = zo.zoomout(pair["C0"], pair["phi_a"], pair["phi_b"], k_end=K_END, mass_b=pair["mass_b"], width_quantum=8)
    pa = np.vstack([pair["phi_a"], rng.standard_normal((pad_a, pair["phi_a"].shape[1]))])
    pb = np.vstack([pair["phi_b"], rng.standard_normal((pad_b, pair["phi_b"].shape[1]))])
    mb_mass = np.r_[pair["mass_b"], np.ones(pad_b)]
    mask_a = np.r_[np.ones(n), np.zeros(pad_a)]
    mask_b = np.r_[np.ones(n), np.zeros(pad_b)]
    import jax

    # Inside a caller's jit (as dfmjax.inference does), with traced masks.
    run = jax.jit(lambda C0, a, b, w, ma, mb: zo.zoomout(C0, a, b, k_end=K_END, mass_b=w, mask_a=ma, mask_b=mb, width_quantum=8))
    C, p2p = run(pair["C0"], pa, pb, mb_mass, mask_a, mask_b)
    p2p = np.asarray(p2p)
    assert p2p.shape == (n + pad_b,)
    assert (p2p[:n] == np.asarray(ref[1])).mean() >= 0.999
    assert p2p[:n].max() < n  # padded vertices of a are never matched
    np.testing.assert_allclose(np.asarray(C), np.asarray(ref[0]), atol=1e-4)


def test_refine_map_directions(pair):
    from dfmjax.spectral import Basis

    ba = Basis(np.zeros(K_END), pair["phi_a"], pair["mass_a"])
    bb = Basis(np.zeros(K_END), pair["phi_b"], pair["mass_b"])
    C, p2p_ba = zo.refine_map(pair["C0"], ba, bb, k_end=K_END, width_quantum=8)
    assert (p2p_ba == pair["perm"]).mean() >= 0.99
    C_ba, p2p_ab = zo.refine_map(pair["C0"], ba, bb, k_end=K_END, direction="ab", width_quantum=8)
    inv = np.argsort(pair["perm"])  # a's vertex x is b's vertex inv[x]
    assert p2p_ab.shape == (pair["n"],)
    assert (p2p_ab == inv).mean() >= 0.99
    C2, p2p2 = zo.zoomout_from_p2p(p2p_ba, pair["phi_a"], pair["phi_b"], k_start=K0, k_end=K_END, mass_b=pair["mass_b"], width_quantum=8)
    assert (np.asarray(p2p2) == pair["perm"]).mean() >= 0.99


@pytest.mark.realdata
def test_faust_pair_matches_pyfm(faust_root):
    """One FAUST_r test pair, 30 -> 40: same point map as pyFM from the same start, error no worse."""
    from dfmjax.mesh import load_mesh

    d = os.path.join(faust_root, "vtx_5k")
    names = ("tr_reg_080", "tr_reg_081")
    meshes = [load_mesh(os.path.join(d, nm + ".off")) for nm in names]
    ba, bb = [laplacian_basis(m, 40) for m in meshes]
    va, vb = [np.loadtxt(os.path.join(d, "corres", nm + ".vts"), dtype=np.int64) - 1 for nm in names]
    # Start: the ground-truth map at k = 20, zero-padded to 30 (a deliberately coarse map).
    C20 = np.linalg.lstsq(bb.evecs[vb, :20], ba.evecs[va, :20], rcond=None)[0]
    C0 = np.zeros((30, 30))
    C0[:20, :20] = C20
    import scipy.sparse as sp
    from pyFM.refine.zoomout import zoomout_refine

    C_ref, p2p_ref = zoomout_refine(C0, ba.evecs, bb.evecs, nit=10, step=1, A2=sp.diags(bb.mass), return_p2p=True)
    C, p2p = zo.zoomout(C0, ba.evecs, bb.evecs, k_end=40, mass_b=bb.mass)
    p2p = np.asarray(p2p)
    assert (p2p == p2p_ref).mean() >= 0.98
    err = lambda p: np.linalg.norm(meshes[0].vertices[p[vb]] - meshes[0].vertices[va], axis=1).mean()  # noqa: E731
    assert err(p2p) <= err(p2p_ref) * 1.02 + 1e-4
    assert err(p2p) < 0.05  # a sensible map (FAUST_r shapes are ~1.7 units tall)
