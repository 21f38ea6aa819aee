import numpy as np
import pytest
import trimesh

from dfmjax import cache
from dfmjax.mesh import Mesh, load_mesh
from dfmjax.spectral import cotangent_laplacian, laplacian_basis, lumped_mass


def _sphere():
    s = trimesh.creation.icosphere(subdivisions=3)
    return Mesh(s.vertices, s.faces, "sphere")


def test_sphere_spectrum():
    # Unit sphere: eigenvalues l(l+1) with multiplicity 2l+1.
    b = laplacian_basis(_sphere(), 9, use_cache=False)
    assert abs(b.evals[0]) < 1e-8
    np.testing.assert_allclose(b.evals[1:4], 2.0, rtol=0.02)
    np.testing.assert_allclose(b.evals[4:9], 6.0, rtol=0.03)
    np.testing.assert_allclose(b.evecs.T @ (b.mass[:, None] * b.evecs), np.eye(9), atol=1e-8)


def test_laplacian_properties():
    m = _sphere()
    W = cotangent_laplacian(m.vertices, m.faces)
    assert abs(W - W.T).max() < 1e-12
    np.testing.assert_allclose(W @ np.ones(m.n_vertices), 0, atol=1e-10)
    assert lumped_mass(m.vertices, m.faces).sum() == pytest.approx(4 * np.pi, rel=0.01)


def test_basis_cache_roundtrip(fresh_cache):
    import pathlib

    root = pathlib.Path(fresh_cache)
    m = _sphere()
    b1 = laplacian_basis(m, 6)
    files = list((root / "basis").glob("*.npz"))
    assert len(files) == 1
    b2 = laplacian_basis(m, 6)
    np.testing.assert_array_equal(b1.evecs, b2.evecs)
    # A different mesh content gets its own entry.
    laplacian_basis(m.replace(vertices=m.vertices * 2), 6)
    assert len(list((root / "basis").glob("*.npz"))) == 2


def test_the_run_cache_is_still_private_after_the_round_trip():
    """Runs after the round trip above: later tests still write into the run's own cache
    (the session's private folder, or $DFMJAX_CACHE), never the user's ~/.cache/dfmjax."""
    import os

    if os.environ.get("DFMJAX_CACHE"):
        assert cache.cache_dir() == os.path.abspath(os.path.expanduser(os.environ["DFMJAX_CACHE"]))
    else:
        assert cache.cache_dir() != os.path.join(os.path.expanduser("~"), ".cache", "dfmjax")


@pytest.mark.realdata
def test_eigenvalues_match_pyfm(faust_root):
    import pyFM.mesh

    path = f"{faust_root}/vtx_5k/tr_reg_080.off"
    ours = laplacian_basis(load_mesh(path), 30, use_cache=False, exact_k=True)
    pm = pyFM.mesh.TriMesh.load(path) if hasattr(pyFM.mesh.TriMesh, "load") else pyFM.mesh.TriMesh(path)
    pm.process(k=30, intrinsic=False, verbose=False)
    rel = np.abs(ours.evals[1:] - pm.eigenvalues[1:]) / pm.eigenvalues[1:]
    assert rel.max() < 1e-4, rel.max()
    assert np.all(ours.evals > -1e-8) and np.isfinite(ours.evecs).all()
