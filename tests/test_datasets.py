import os

import numpy as np
import pytest

from dfmjax.datasets import ShapeDataset, read_vts
from dfmjax.errors import DfmError
from dfmjax.geodesic import GeodesicDistances
from dfmjax.metrics import cumulative_curve, landmark_errors, map_error


def p2p_from_fmap_np(C_ab: np.ndarray, evecs_a: np.ndarray, evecs_b: np.ndarray) -> np.ndarray:
    """Reference numpy point map, independent of :mod:`dfmjax.pointmaps`: ``p2p_ba`` ``(n_b,)``,
    the nearest row of ``evecs_a C_abᵀ`` (KD-tree) for each row of ``evecs_b``."""
    from scipy.spatial import cKDTree

    k_b, k_a = C_ab.shape
    emb_a = np.asarray(evecs_a)[:, :k_a] @ C_ab.T
    return cKDTree(emb_a).query(np.asarray(evecs_b)[:, :k_b])[1]


A, B = "tr_reg_080", "tr_reg_085"


@pytest.fixture(scope="module")
def faust(faust_root):
    return ShapeDataset(faust_root)


@pytest.fixture(scope="module")
def geo_b(faust):
    return GeodesicDistances(faust.mesh(B), cutoff=0.08)


@pytest.mark.realdata
def test_layout_and_split(faust):
    assert len(faust) == 100
    assert faust.split("train")[0] == "tr_reg_000" and len(faust.split("train")) == 80
    assert len(faust.split("test")) == 20
    pairs = faust.pairs("test")
    assert len(pairs) == 380 and all(a != b for a, b in pairs)
    selfs = faust.pairs("test_self")  # the 400-pair convention's other 20
    assert selfs == [(a, a) for a in faust.split("test")] and len(set(selfs) | set(pairs)) == 400
    with pytest.raises(DfmError):
        faust.pairs("nosplit_self")  # not a split: read as a pairs file, which does not exist
    assert len(faust.landmarks(A)) == 5000 and faust.landmarks(A).min() >= 0


@pytest.mark.realdata
@pytest.mark.parametrize("kind", ["direct", "symmetric"])
def test_ground_truth_scores_zero_on_unambiguous_landmarks(faust, geo_b, kind):
    gt = faust.ground_truth(A, B, kind)
    # Landmarks whose source vertex is shared with a landmark that has another
    # target are ambiguous for any vertex map (docs/method.md §4): keep the others.
    uniq, inv = np.unique(gt.src, return_inverse=True)
    n_targets = np.array([len(set(gt.tgt[inv == u])) for u in range(len(uniq))])
    clean = n_targets[inv] == 1
    p2p = faust.gt_p2p(A, B, kind)
    errs = landmark_errors(p2p, gt, geo_b)
    assert clean.mean() > 0.5
    assert np.all(errs[clean] == 0)
    # On all landmarks the ground-truth vertex map sits at the documented floor (~0.43).
    assert 0.3 < 100 * errs.mean() < 0.6


@pytest.mark.realdata
@pytest.mark.parametrize("kind", ["direct", "symmetric"])
def test_gt_fmap_orthogonality_and_recovered_map(faust, geo_b, kind):
    C = faust.gt_fmap(A, B, kind, 30)
    ortho = np.linalg.norm(C.T @ C - np.eye(30))
    print(f"{kind}: ||C^T C - I||_F = {ortho:.3f} at k=30")
    assert ortho < (0.5 if kind == "direct" else 1.2)
    p2p_ab = p2p_from_fmap_np(faust.gt_fmap(B, A, kind, 30), faust.basis(B, 30).evecs, faust.basis(A, 30).evecs)
    err = map_error(p2p_ab, faust.ground_truth(A, B, kind), geo_b)
    print(f"{kind}: error of the spectral NN map from C_gt (k=30) = {err:.2f}")
    # The learned maps are k = 30 functional maps trained towards C_gt, so C_gt's own map
    # must beat what a learned k = 30 map is reported to reach on FAUST_r before ZoomOut:
    # direct 3.1 (the paper's Table 1, raw), symmetric 3.72 (the committed checkpoint's raw
    # maps on the 380 test pairs, benchmarks/results/faust_cpu_test380_raw.json; the paper
    # gives no raw symmetric figure). Measured on this pair: 1.77 / 2.70.
    assert err < {"direct": 3.1, "symmetric": 3.72}[kind]


@pytest.mark.realdata
def test_self_symmetry_twice_is_identity(faust):
    lm, sym = faust.landmarks(A), faust.sym_landmarks(A)
    p2p = faust.gt_p2p(A, A, "self_symmetry")
    twice = p2p[p2p[lm]]
    v = faust.mesh(A).vertices
    d = np.linalg.norm(v[twice] - v[lm], axis=1)
    rel = d / np.sqrt(faust.area(A))
    print(f"self-symmetry twice: mean |x - s(s(x))| / sqrt(area) = {rel.mean():.4f}, exact for {np.mean(d == 0):.0%}")
    # vertex-level composition is exact only up to the vertex spacing (~0.015)
    assert rel.mean() < 0.015 and np.mean(d == 0) > 0.2
    C = faust.gt_fmap(A, A, "self_symmetry", 30)
    assert np.linalg.norm(C @ C - np.eye(30)) < 1.0


@pytest.mark.realdata
def test_metric_matches_exact_gdist_within_1pct(faust):
    import gdist

    rng = np.random.default_rng(0)
    for name in (A, B):
        mesh = faust.mesh(name)
        geo = GeodesicDistances(mesh, cutoff=0.05)
        src = rng.choice(mesh.n_vertices, 4, replace=False)
        dst = rng.choice(mesh.n_vertices, 200)
        v, f = mesh.vertices, mesh.faces.astype(np.int32)
        ours = np.concatenate([geo.pairwise(np.full(200, s), dst) for s in src])
        ref = np.concatenate([gdist.compute_gdist(v, f, np.array([s], np.int32))[dst] for s in src])
        # near pairs come from the local matrix, far ones from full rows: both exact
        assert np.all(np.abs(ours - ref) <= 0.01 * ref + 1e-6)
        assert (ours < geo.cutoff).any() and (ours > geo.cutoff).any()


def test_cumulative_curve():
    c = cumulative_curve(np.array([0.0, 0.1, 0.2, 0.3]), np.array([0.0, 0.15, 1.0]))
    np.testing.assert_allclose(c, [0.25, 0.5, 1.0])


def test_bad_ground_truth_files(tmp_path):
    d = tmp_path / "ds" / "meshes"
    (d / "corres").mkdir(parents=True)
    (d / "a.off").write_text("OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    ds = ShapeDataset(str(tmp_path / "ds"))
    with pytest.raises(DfmError, match="ground-truth file is missing"):
        ds.landmarks("a")
    (d / "corres" / "a.vts").write_text("1\n2\n9\n")
    with pytest.raises(DfmError, match="out of range"):
        ds.landmarks("a")
    (d / "corres" / "a.vts").write_text("1\n2\nx\n")
    with pytest.raises(DfmError, match="cannot parse"):
        ds.landmarks("a")
    (d / "corres" / "a.vts").write_text("1\n2\n3\n")
    assert list(ds.landmarks("a")) == [0, 1, 2]
    (d / "corres" / "a.sym.vts").write_text("1\n2\n")
    with pytest.raises(DfmError, match="expected 3"):
        ds.sym_landmarks("a")
    with pytest.raises(DfmError, match="no shape named"):
        ds.mesh("zzz")
    assert ds.split("train") == ["a"]  # no split file: every shape trains (an unlabelled folder trains as it is)
    with pytest.raises(DfmError, match="split"):
        ds.split("test")


@pytest.mark.parametrize("cutoff", [0.0, 0.1])
def test_geodesics_exact_with_and_without_local_matrix(tmp_path, monkeypatch, cutoff):
    """cutoff=0: truncated rows, full rows beyond them; both settings equal gdist's exact distances."""
    import gdist
    import trimesh

    from dfmjax.mesh import Mesh

    monkeypatch.setenv("DFMJAX_CACHE", str(tmp_path))
    s = trimesh.creation.icosphere(subdivisions=2)
    v = np.asarray(s.vertices) * np.array([1.0, 0.7, 1.3])
    mesh = Mesh(v, np.asarray(s.faces), "blob")
    rng = np.random.default_rng(1)
    src = rng.integers(0, mesh.n_vertices, 60)
    dst = rng.integers(0, mesh.n_vertices, 60)
    src[:5] = dst[:5]
    geo = GeodesicDistances(mesh, cutoff=cutoff, row_radius=0.1)
    ours = geo.pairwise(src, dst)
    ref = np.array([gdist.compute_gdist(v, s.faces.astype(np.int32), np.array([a], np.int32))[b] for a, b in zip(src, dst)])
    ref[:5] = 0.0
    np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-6)
    assert geo._local is None if cutoff == 0 else geo._local is not None
    near = ref < 0.1 * geo.sqrt_area
    assert near[5:].any() and (~near).any()  # both the truncated rows and the full-row fallback are used
    if cutoff == 0:
        assert len(geo._trows) > 0 and len(geo._rows) > 0
        again = GeodesicDistances(mesh, cutoff=0.0, row_radius=0.1)  # from the cache
        np.testing.assert_array_equal(again.pairwise(src, dst), ours)
        assert len(again._trows) == len(geo._trows)
    with pytest.raises(ValueError, match="cutoff"):
        GeodesicDistances(mesh, cutoff=-1.0)


def test_landmark_subset():
    from dfmjax.datasets import landmark_subset

    a = landmark_subset(5000, 300, seed=0)
    assert a.dtype == bool and a.shape == (5000,) and a.sum() == 300
    assert np.array_equal(a, landmark_subset(5000, 300, seed=0))
    assert not np.array_equal(a, landmark_subset(5000, 300, seed=1))
    assert landmark_subset(50, 0).all() and landmark_subset(50, 80).all()


def test_named_splits_are_disjoint_and_hold_out_what_they_say():
    """dfmjax.splits: the paper's FAUST_r split (fit 000-069, val 070-079, test 080-099) and the
    leave-pose-out split, whose training shapes are never in an unseen pose."""
    from dfmjax import splits

    fit, val, test = (splits.part("faust", w) for w in ("fit", "val", "test"))
    assert (fit[0], fit[-1], len(fit)) == ("tr_reg_000", "tr_reg_069", 70)
    assert (val[0], val[-1], len(val)) == ("tr_reg_070", "tr_reg_079", 10)
    assert (test[0], test[-1], len(test)) == ("tr_reg_080", "tr_reg_099", 20)
    assert splits.part("faust", "train") == fit + val
    for name in splits.SPLITS:
        parts = [set(splits.part(name, w)) for w in ("fit", "val", "test")]
        assert all(not (x & y) for i, x in enumerate(parts) for y in parts[i + 1:]), name
    assert not {splits.faust_pose(n) for n in splits.part("faust_unseen_poses", "fit")} & set(splits.UNSEEN_POSES)
    with pytest.raises(KeyError, match="unknown split"):
        splits.part("faust_r", "fit")
