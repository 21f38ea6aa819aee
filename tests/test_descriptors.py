"""WKS / HKS: naive reference, agreement with pyFM, intrinsic invariances."""

import os

import numpy as np
import pytest

from dfmjax.descriptors import hks, hks_from_eig, hks_times, wks, wks_energies, wks_from_eig
from dfmjax.mesh import Mesh, load_mesh
from dfmjax.spectral import laplacian_basis

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def blob():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=2)
    v = np.asarray(s.vertices) * np.array([1.0, 1.7, 0.6])
    v = v + 0.15 * np.sin(2.0 * v[:, [1, 2, 0]] + 0.3)
    return Mesh(v, np.asarray(s.faces), "blob")


@pytest.fixture(scope="module")
def blob_basis(blob):
    return laplacian_basis(blob, 20, use_cache=False)


def test_wks_matches_naive_loop():
    rng = np.random.default_rng(0)
    evals = np.concatenate([[1e-13], np.sort(rng.uniform(1, 50, 9))])
    evecs = rng.standard_normal((7, 10))
    e, sigma = wks_energies(evals, 5)
    ref = np.zeros((7, 5))
    for t in range(5):
        c = np.array([np.exp(-((e[t] - np.log(evals[j])) ** 2) / (2 * sigma**2)) for j in range(1, 10)])
        for i in range(7):
            ref[i, t] = sum(c[j - 1] * evecs[i, j] ** 2 for j in range(1, 10)) / c.sum()
    np.testing.assert_allclose(wks_from_eig(evals, evecs, 5), ref, rtol=1e-12)
    # the grid: 7 * log-range / n wide, 2 sigma in from each end
    lr = np.log(evals[-1]) - np.log(evals[1])
    assert sigma == pytest.approx(7 * lr / 5)
    assert e[0] == pytest.approx(np.log(evals[1]) + 2 * sigma) and e[-1] == pytest.approx(np.log(evals[-1]) - 2 * sigma)


def test_hks_matches_naive_loop():
    rng = np.random.default_rng(1)
    evals = np.concatenate([[0.0], np.sort(rng.uniform(1, 50, 5))])
    evecs = rng.standard_normal((4, 6))
    t = hks_times(evals, 3)
    ref = np.array([[sum(np.exp(-tt * evals[j]) * evecs[i, j] ** 2 for j in range(6)) for tt in t] for i in range(4)])
    ref /= np.array([sum(np.exp(-tt * evals[j]) for j in range(6)) for tt in t])[None]
    np.testing.assert_allclose(hks_from_eig(evals, evecs, 3), ref, rtol=1e-12)
    np.testing.assert_allclose(t[[0, -1]], [4 * np.log(10) / evals[-1], 4 * np.log(10) / evals[1]])


def test_agrees_with_pyfm_on_the_same_basis(blob_basis):
    from pyFM.signatures.HKS_functions import auto_HKS
    from pyFM.signatures.WKS_functions import auto_WKS

    b = blob_basis
    np.testing.assert_allclose(wks(b, 12), auto_WKS(b.evals, b.evecs, 12), rtol=1e-10)
    np.testing.assert_allclose(hks(b, 9), auto_HKS(b.evals, b.evecs, 9), rtol=1e-10)
    w = wks(b, 12, scaled=False)
    assert not np.allclose(w, wks(b, 12))


def test_intrinsic_invariance_mirror_and_permutation(blob, blob_basis):
    mir = Mesh(blob.vertices * np.array([1.0, -1.0, 1.0]), blob.faces[:, ::-1], "mirror")
    w0 = wks(blob_basis, 10)
    np.testing.assert_allclose(wks(laplacian_basis(mir, 20, use_cache=False), 10), w0, rtol=1e-6, atol=1e-9)
    perm = np.random.default_rng(2).permutation(blob.n_vertices)
    pm = Mesh(blob.vertices[perm], np.argsort(perm)[blob.faces], "perm")
    np.testing.assert_allclose(wks(laplacian_basis(pm, 20, use_cache=False), 10), w0[perm], rtol=1e-5, atol=1e-8)


def test_bad_sigma_raises(blob_basis):
    with pytest.raises(ValueError):
        wks_from_eig(blob_basis.evals, blob_basis.evecs, energies=np.zeros(3), sigma=0.0)


@pytest.mark.realdata
def test_wks_matches_pyfm_pipeline_on_faust(faust_root):
    """Ours (dfmjax basis + WKS) against pyFM's own pipeline (its TriMesh eigenbasis + mesh_WKS), k = 50."""
    from pyFM.mesh import TriMesh
    from pyFM.signatures.WKS_functions import mesh_WKS

    m = load_mesh(os.path.join(faust_root, "vtx_5k", "tr_reg_080.off"))
    pm = TriMesh(m.vertices, m.faces)
    pm.process(k=50, intrinsic=False, verbose=False)
    ref = mesh_WKS(pm, 30, k=50)
    ours = wks(laplacian_basis(m, 50), 30)
    rel = np.linalg.norm(ours - ref, axis=0) / np.linalg.norm(ref, axis=0)
    assert rel.max() < 1e-6, rel.max()
