"""The embedded synthetic family: exact symmetry, validity, near-isometry, ground truth on disk."""

import json
import os
import warnings

import numpy as np
import pytest

from dfmjax import synthetic
from dfmjax.errors import DfmError
from dfmjax.mesh import load_mesh, validate_mesh

MIRROR = np.array([-1.0, 1.0, 1.0])
NO_GLOBAL = dict(yaw_deg=0.0, tilt_deg=0.0, scale_jitter=0.0, translate=0.0)


@pytest.fixture(scope="module")
def template():
    return synthetic.generate_template(2)


@pytest.fixture(scope="module")
def samples(template):
    return [synthetic.generate_shape(template, s, name=f"s{s}") for s in range(4)]


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("synth") / "fam")
    return synthetic.write_family(root, n_train=2, n_test=2, seed=3)


def _edges(faces):
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _canonical_faces(faces):
    """Rotate each oriented triangle so its smallest index comes first; sort the rows."""
    f = np.asarray(faces)
    k = np.argmin(f, axis=1)
    rot = np.stack([f[np.arange(len(f)), (k + j) % 3] for j in range(3)], axis=1)
    return rot[np.lexsort(rot.T[::-1])]


def _assert_closed_oriented_genus0(mesh):
    f = mesh.faces
    he = np.stack([f.ravel(), np.roll(f, -1, axis=1).ravel()], axis=1)
    uniq, counts = np.unique(he, axis=0, return_counts=True)
    assert counts.max() == 1, "a half-edge is used twice: inconsistent orientation or non-manifold"
    keys = set(map(tuple, uniq))
    assert all((b, a) in keys for a, b in uniq), "the mesh has a boundary"
    assert mesh.n_vertices - len(_edges(f)) + mesh.n_faces == 2, "Euler characteristic is not 2"
    v = mesh.vertices
    vol = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0
    assert vol > 0, "faces are not outward oriented"


# ---- the template ------------------------------------------------------------------------
def test_template_exactly_mirror_symmetric(template):
    mesh, sym = template
    v = mesh.vertices
    n = mesh.n_vertices
    assert 1500 <= n <= 3000
    assert np.array_equal(sym[sym], np.arange(n)), "sym applied twice is not the identity"
    assert np.array_equal(v[sym], v * MIRROR), "positions do not mirror exactly"
    mid = sym == np.arange(n)
    assert mid.any() and np.all(v[mid, 0] == 0.0)
    assert np.all(v[~mid, 0] != 0.0)
    # faces mirror onto faces with their orientation flipped
    mirrored = synthetic.mirror_faces(mesh.faces, sym)
    assert np.array_equal(_canonical_faces(mirrored), _canonical_faces(mesh.faces))
    # a reflection with the orientation kept would NOT map faces onto faces
    unflipped = sym[mesh.faces]
    assert not np.array_equal(_canonical_faces(unflipped), _canonical_faces(mesh.faces))


def test_template_is_a_valid_upright_figure(template):
    mesh, _ = template
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # several components would warn
        validate_mesh(mesh)
    _assert_closed_oriented_genus0(mesh)
    ext = np.ptp(mesh.vertices, axis=0)
    assert ext[1] == ext.max() and 0.9 < ext[1] < 1.1, "y is the vertical axis, about unit height"


def test_skinning_weights_partition_of_unity_and_symmetric(template):
    mesh, sym = template
    w = synthetic.skinning_weights(mesh, sym)
    assert w.shape[0] == mesh.n_vertices and np.all(w >= 0)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-12)
    mirror = [b["mirror"] for b in synthetic._skeleton()]
    np.testing.assert_allclose(w[sym][:, mirror], w, atol=1e-12)
    # every bone drives some part of the surface
    assert np.all(w.max(axis=0) > 0.6)
    assert np.all(np.bincount(w.argmax(axis=1), minlength=w.shape[1]) >= 50)


# ---- samples -----------------------------------------------------------------------------
def test_samples_valid_and_resampled(template, samples):
    tmesh, sym = template
    counts = set()
    for mesh, lm, lm_sym in samples:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            validate_mesh(mesh)
        _assert_closed_oriented_genus0(mesh)
        assert 1500 <= mesh.n_vertices <= tmesh.n_vertices
        assert lm.shape == lm_sym.shape and len(np.unique(lm)) == len(lm)
        counts.add(mesh.n_vertices)
    assert len(counts) > 1, "resampling should give different vertex counts"
    # same landmark count everywhere: line i is the same template landmark in every shape
    assert len({len(s[1]) for s in samples}) == 1


def test_no_self_contact(samples):
    """No two points far apart on the surface come close in space (a proxy for
    self-intersection: at 2.5x the default joint ranges this finds hundreds of pairs)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    for mesh, _, _ in samples:
        v = mesh.vertices
        e = _edges(mesh.faces)
        w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
        g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(v),) * 2).tocsr()
        pairs = cKDTree(v).query_pairs(0.01, output_type="ndarray")
        src = np.unique(pairs[:, 0])
        d = dijkstra(g, directed=False, indices=src, limit=0.1)
        row = np.searchsorted(src, pairs[:, 0])
        assert np.all(d[row, pairs[:, 1]] < 0.05), "surface points far apart on the surface touch"


def test_vertex_orders_differ(samples):
    lms = [s[1] for s in samples]
    for i in range(len(lms)):
        for j in range(i + 1, len(lms)):
            assert not np.array_equal(lms[i], lms[j])
    # even without resampling (same vertex set), each sample has its own order
    mesh, sym = synthetic.generate_template(2)
    a = synthetic.generate_shape((mesh, sym), 1, resample=False)[1]
    b = synthetic.generate_shape((mesh, sym), 2, resample=False)[1]
    assert np.array_equal(np.sort(a), np.arange(mesh.n_vertices)) and not np.array_equal(a, b)


def test_near_isometry(template):
    tmesh, _ = template
    e = _edges(tmesh.faces)
    l0 = np.linalg.norm(tmesh.vertices[e[:, 0]] - tmesh.vertices[e[:, 1]], axis=1)
    means = []
    for s in range(3):
        mesh, lm, _ = synthetic.generate_shape(template, s, resample=False, **NO_GLOBAL)
        v = np.empty_like(mesh.vertices)
        v[np.arange(tmesh.n_vertices)] = mesh.vertices[lm]  # back to template order
        r = np.abs(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1) / l0 - 1.0)
        means.append(r.mean())
        # measured over seeds 0-29: mean <= 0.051, 95th percentile <= 0.19, max <= 0.62
        assert r.mean() < 0.07 and np.percentile(r, 95) < 0.25 and r.max() < 1.0
        # ... and it is a real articulation, not the template
        assert np.abs(v - tmesh.vertices).max() > 0.05
    assert max(means) > 0.01
    # articulation 0 is the template itself
    mesh, lm, _ = synthetic.generate_shape(template, 0, resample=False, articulation=0.0, **NO_GLOBAL)
    np.testing.assert_allclose(mesh.vertices[lm], tmesh.vertices, atol=1e-12)


def test_near_isometry_after_resampling(template, samples):
    """Template edges between two landmarks keep their length up to articulation and scale."""
    tmesh, sym = template
    lm_t = synthetic.template_landmarks(sym)
    pos = np.full(tmesh.n_vertices, -1)
    pos[lm_t] = np.arange(len(lm_t))
    e = _edges(tmesh.faces)
    e = e[(pos[e[:, 0]] >= 0) & (pos[e[:, 1]] >= 0)]
    assert len(e) > 500
    l0 = np.linalg.norm(tmesh.vertices[e[:, 0]] - tmesh.vertices[e[:, 1]], axis=1)
    for mesh, lm, _ in samples:
        v = mesh.vertices[lm[pos[e]]]  # (E, 2, 3)
        ratio = np.linalg.norm(v[:, 0] - v[:, 1], axis=1) / l0
        r = np.abs(ratio / np.median(ratio) - 1.0)  # global scale jitter removed
        assert r.mean() < 0.07 and np.percentile(r, 95) < 0.25


def test_samples_are_not_extrinsically_symmetric(template, samples):
    """Distances between landmarks equal those between their mirror images on the template
    (exactly), but not on an articulated sample (left and right poses differ)."""
    tmesh, sym = template
    rng = np.random.default_rng(0)
    lm_t = synthetic.template_landmarks(sym)
    i, j = rng.integers(0, len(lm_t), size=(2, 2000))
    tv = tmesh.vertices
    d = np.linalg.norm(tv[lm_t[i]] - tv[lm_t[j]], axis=1)
    ds = np.linalg.norm(tv[sym[lm_t[i]]] - tv[sym[lm_t[j]]], axis=1)
    assert np.array_equal(d, ds)
    for mesh, lm, lm_sym in samples:
        v = mesh.vertices
        d = np.linalg.norm(v[lm[i]] - v[lm[j]], axis=1)
        ds = np.linalg.norm(v[lm_sym[i]] - v[lm_sym[j]], axis=1)
        assert np.mean(np.abs(d - ds) / np.maximum(d, 1e-9)) > 0.02


def test_symmetric_ground_truth_is_the_reflection(template):
    """Unposed (articulation 0, no global jitter) but resampled and re-ordered: the vertex of
    the mirrored landmark sits exactly at the mirror image of the landmark."""
    tmesh, sym = template
    mesh, lm, lm_sym = synthetic.generate_shape(template, 5, articulation=0.0, **NO_GLOBAL)
    v = mesh.vertices
    np.testing.assert_allclose(v[lm_sym], v[lm] * MIRROR, atol=1e-12)
    np.testing.assert_allclose(v[lm], tmesh.vertices[synthetic.template_landmarks(sym)], atol=1e-12)
    # resampling moved the other vertices off the template's vertices
    others = np.setdiff1d(np.arange(mesh.n_vertices), lm)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(tmesh.vertices).query(v[others])
    assert np.median(d) > 1e-4


def test_self_symmetry_is_an_involution(samples):
    for mesh, lm, lm_sym in samples:
        s = np.full(mesh.n_vertices, -1)
        s[lm] = lm_sym  # the self-symmetry as a (partial) point map
        assert np.all(s[lm_sym] >= 0), "the landmark set is not mirror-closed"
        assert np.array_equal(s[s[lm]], lm)
        assert np.mean(s[lm] != lm) > 0.9  # only midline landmarks are fixed


def test_determinism(template):
    a = synthetic.generate_shape(template, 11)
    b = synthetic.generate_shape(template, 11)
    c = synthetic.generate_shape(template, 12)
    assert np.array_equal(a[0].vertices, b[0].vertices) and np.array_equal(a[0].faces, b[0].faces)
    assert np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])
    assert a[0].n_vertices != c[0].n_vertices or not np.array_equal(a[0].vertices, c[0].vertices)
    ss = np.random.SeedSequence([4, 2])
    assert np.array_equal(synthetic.generate_shape(template, ss)[0].vertices,
                          synthetic.generate_shape(template, ss)[0].vertices)


def test_jax_key_seed(template):
    import jax

    a = synthetic.generate_shape(template, jax.random.PRNGKey(7))[0]
    b = synthetic.generate_shape(template, jax.random.key(7))[0]
    assert np.array_equal(a.vertices, b.vertices)


# ---- on disk -----------------------------------------------------------------------------
def _read_vts(path):
    return np.loadtxt(path, dtype=np.int64, ndmin=1) - 1


def test_family_layout_and_ground_truth_round_trip(family, template):
    with open(os.path.join(family, "family.json")) as fh:
        meta = json.load(fh)
    names = meta["names"]
    assert open(os.path.join(family, "train.txt")).read().split() == names[:2]
    assert open(os.path.join(family, "test.txt")).read().split() == names[2:]
    pairs = [ln.split() for ln in open(os.path.join(family, "test_pairs.txt"))]
    assert sorted(map(tuple, pairs)) == [(names[2], names[3]), (names[3], names[2])]
    shapes = {}
    for nm in names:
        mesh = load_mesh(os.path.join(family, "shapes", nm + ".off"))
        lm = _read_vts(os.path.join(family, "shapes", "corres", nm + ".vts"))
        lm_sym = _read_vts(os.path.join(family, "shapes", "corres", nm + ".sym.vts"))
        assert len(lm) == len(lm_sym) == meta["n_landmarks"]
        assert lm.min() >= 0 and lm.max() < mesh.n_vertices
        shapes[nm] = (mesh, lm, lm_sym)
    # the files hold exactly what the generator returns (1-based, same order)
    m0, lm0, ls0 = synthetic.generate_shape(template, np.random.SeedSequence([3, 0]))
    assert np.array_equal(shapes[names[0]][1], lm0) and np.array_equal(shapes[names[0]][2], ls0)
    np.testing.assert_allclose(shapes[names[0]][0].vertices, m0.vertices, atol=1e-8)
    # direct ground truth composed with self-symmetry gives the symmetric one, both ways round
    sampled = _read_vts(os.path.join(family, "shapes", "corres", "sampleID.vts"))
    tm, sym = template
    where = {t: i for i, t in enumerate(sampled)}
    sigma = np.array([where[t] for t in sym[sampled]])  # landmark i's mirror is landmark sigma[i]
    for a in names:
        for b in names:
            _, la, sa = shapes[a]
            _, lb, sb = shapes[b]
            # self-symmetry of A, then the direct map A -> B
            self_a = dict(zip(la, range(len(la))))
            assert np.array_equal(lb[[self_a[x] for x in sa]], sb)
            # the direct map A -> B, then the self-symmetry of B
            self_b = dict(zip(lb, sb))
            assert np.array_equal(np.array([self_b[x] for x in lb]), sb)
            assert np.array_equal(la[sigma], sa)
    # the template written next to the shapes is the exact symmetric one
    t_disk = load_mesh(os.path.join(family, "template", "template.off"))
    t_sym = _read_vts(os.path.join(family, "template", "template.sym.vts"))
    assert np.array_equal(t_sym, sym)
    assert np.array_equal(t_disk.vertices[t_sym], t_disk.vertices * MIRROR)


def test_family_reused_rewritten_and_refused(family, tmp_path):
    meta = os.path.join(family, "family.json")
    off = os.path.join(family, "shapes", "synth_000.off")
    t_meta, t_off = os.stat(meta).st_mtime_ns, os.stat(off).st_mtime_ns
    assert synthetic.write_family(family, n_train=2, n_test=2, seed=3) == family
    assert os.stat(meta).st_mtime_ns == t_meta and os.stat(off).st_mtime_ns == t_off, "not reused"
    # same parameters elsewhere: identical files
    other = synthetic.write_family(str(tmp_path / "again"), n_train=2, n_test=2, seed=3)
    for rel in ("shapes/synth_001.off", "shapes/corres/synth_003.sym.vts", "test_pairs.txt"):
        assert open(os.path.join(family, rel)).read() == open(os.path.join(other, rel)).read()
    # different parameters: rewritten, stale shapes removed
    synthetic.write_family(other, n_train=1, n_test=1, seed=4, articulation=0.5)
    assert not os.path.exists(os.path.join(other, "shapes", "synth_003.off"))
    assert json.load(open(os.path.join(other, "family.json")))["params"]["seed"] == 4
    assert open(os.path.join(family, "shapes", "synth_001.off")).read() != open(
        os.path.join(other, "shapes", "synth_001.off")).read()
    # a folder that is not a synthetic family is never written into
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("user data")
    with pytest.raises(DfmError, match="family.json"):
        synthetic.write_family(str(foreign), n_train=1, n_test=1)
    assert os.listdir(foreign) == ["mine.txt"]
    # an interrupted write (family.json not marked complete) is redone
    meta_path = os.path.join(other, "family.json")
    meta = json.load(open(meta_path))
    meta["complete"] = False
    open(meta_path, "w").write(json.dumps(meta))
    os.unlink(os.path.join(other, "shapes", "corres", "synth_001.vts"))
    synthetic.write_family(other, n_train=1, n_test=1, seed=4, articulation=0.5)
    assert json.load(open(meta_path))["complete"] and os.path.isfile(
        os.path.join(other, "shapes", "corres", "synth_001.vts"))


def test_default_root_under_cache_dir():
    from dfmjax import cache

    root = synthetic.default_family_root()
    assert os.path.commonpath([root, cache.cache_dir()]) == cache.cache_dir()


def test_family_reads_as_a_dataset(family):
    from dfmjax import datasets

    ds = datasets.ShapeDataset(family)
    assert sorted(ds.names) == json.load(open(os.path.join(family, "family.json")))["names"]
    nm = ds.names[0]
    assert np.array_equal(ds.landmarks(nm), _read_vts(os.path.join(family, "shapes", "corres", nm + ".vts")))
