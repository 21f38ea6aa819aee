"""Tests of dfmjax.perturb: determinism, monotone strength, carried ground truth, valid meshes."""

import os
import warnings

import numpy as np
import pytest

from dfmjax import perturb as P
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, load_mesh, mean_edge_length, total_area, validate_mesh

NOISE_ONLY = ("noise", "shot_noise", "local_scale")  # vertex set and connectivity unchanged
SUBSET = ("holes", "micro_holes", "topology")  # output vertices are a subset of the input's


def _ellipsoid() -> Mesh:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    # An ellipsoid far from unit area and off the origin: the module must work in its own frame.
    return Mesh(np.asarray(s.vertices) * [3.0, 2.4, 1.8] + [5.0, -2.0, 1.0], np.asarray(s.faces), "ellipsoid")


def _bent_tube(n_around: int = 16, gap: float = 0.5, half_len: float = 4.0) -> Mesh:
    """A radius-1 capsule bent into a C whose rounded tips face each other across ``gap``.

    Rings are dense near the tips so that the shortcut discs grow ring by ring.
    """
    cap = np.concatenate([np.arange(1, 13) * 0.04, np.linspace(0.48, np.pi / 2, 9)[1:]])
    body = np.linspace(-half_len, half_len, int(2 * half_len / 0.25) + 1)[1:-1]
    prof = [(-half_len - np.cos(s), np.sin(s)) for s in cap]
    prof += [(z, 1.0) for z in body]
    prof += [(half_len + np.cos(s), np.sin(s)) for s in cap[::-1]]
    z = np.array([p[0] for p in prof])
    r = np.array([p[1] for p in prof])
    t = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    nr = len(z)
    ring = np.stack([np.outer(r, np.cos(t)), np.outer(r, np.sin(t)), np.repeat(z[:, None], n_around, 1)], -1)
    v = np.concatenate([[[0, 0, -half_len - 1.0]], ring.reshape(-1, 3), [[0, 0, half_len + 1.0]]])
    top = len(v) - 1

    def idx(i, j):
        return 1 + i * n_around + (j % n_around)

    f = []
    for j in range(n_around):
        f.append((0, idx(0, j + 1), idx(0, j)))
        f.append((top, idx(nr - 1, j), idx(nr - 1, j + 1)))
        for i in range(nr - 1):
            f.append((idx(i, j), idx(i, j + 1), idx(i + 1, j + 1)))
            f.append((idx(i, j), idx(i + 1, j + 1), idx(i + 1, j)))
    f = np.array(f)
    radius = (2 * (half_len + 1.0) + gap) / (2 * np.pi)
    th = v[:, 2] / radius
    vb = np.stack([(radius + v[:, 0]) * np.cos(th), (radius + v[:, 0]) * np.sin(th), v[:, 1]], 1)
    vol = np.einsum("ij,ij->i", vb[f[:, 0]], np.cross(vb[f[:, 1]], vb[f[:, 2]])).sum()
    return Mesh(vb, f if vol > 0 else f[:, ::-1], "bent_tube")


def _landmarks(n: int):
    rng = np.random.default_rng(3)
    direct = rng.integers(0, n, 400)
    direct[:10] = direct[0]  # several landmarks on one vertex, as in FAUST_r
    return {"direct": direct, "sym": rng.permutation(n)[:250]}


@pytest.fixture(scope="module")
def ellipsoid():
    return validate_mesh(_ellipsoid())


@pytest.fixture(scope="module")
def tube():
    return validate_mesh(_bent_tube())


@pytest.fixture(scope="module")
def runs(ellipsoid, tube):
    """Every kind at every level, seed 0 (computed once): {kind: (mesh, landmarks, [Perturbed] * 5)}."""
    out = {}
    for kind in P.KINDS:
        mesh = tube if kind == "topology" else ellipsoid
        lms = _landmarks(mesh.n_vertices)
        out[kind] = (mesh, lms, [P.perturb(mesh, lms, kind, level, 0) for level in P.LEVELS])
    return out


def _same(a: P.Perturbed, b: P.Perturbed) -> bool:
    return (
        np.array_equal(a.mesh.vertices, b.mesh.vertices)
        and np.array_equal(a.mesh.faces, b.mesh.faces)
        and all(np.array_equal(a.landmarks[k], b.landmarks[k]) for k in a.landmarks)
        and all(np.array_equal(a.kept[k], b.kept[k]) for k in a.kept)
        and a.distortion == b.distortion
    )


def _euler(mesh):
    return P.euler_characteristic(mesh)


def test_kinds_and_bad_inputs(ellipsoid):
    assert set(P.KINDS) == {"noise", "shot_noise", "holes", "micro_holes", "local_scale", "sampling", "topology"}
    lms = {"direct": np.arange(5)}
    with pytest.raises(DfmError, match="unknown perturbation"):
        P.perturb(ellipsoid, lms, "twist", 1, 0)
    for bad in (0, 6, 2.5, True):
        with pytest.raises(DfmError, match="level"):
            P.perturb(ellipsoid, lms, "noise", bad, 0)
    with pytest.raises(DfmError, match="outside"):
        P.perturb(ellipsoid, {"direct": np.array([0, ellipsoid.n_vertices])}, "noise", 1, 0)
    with pytest.raises(DfmError, match="seed"):
        P.perturb(ellipsoid, lms, "noise", 1, np.random.default_rng(0))
    with pytest.raises(DfmError, match="unexpected keyword"):
        P.perturb(ellipsoid, lms, "noise", 1, 0, n_holes=3)


@pytest.mark.parametrize("kind", P.KINDS)
def test_deterministic_by_seed(kind, runs):
    mesh, lms, res = runs[kind]
    again = P.perturb(mesh, lms, kind, 3, np.random.SeedSequence(0))  # the same seed, another spelling
    assert _same(again, res[2])
    if kind != "topology":  # the tube has a single contact region: every seed glues the same tips
        assert not _same(P.perturb(mesh, lms, kind, 3, 1), res[2])


@pytest.mark.parametrize("kind", P.KINDS)
def test_strength_increases_distortion(kind, runs):
    d = np.array([r.distortion for r in runs[kind][2]])
    assert np.all(d > 0), d
    assert np.all(np.diff(d) > 0), f"{kind}: distortion not increasing with level: {d}"


@pytest.mark.parametrize("kind", P.KINDS)
def test_outputs_valid_and_ground_truth_carried(kind, runs):
    mesh, lms, res = runs[kind]
    for r in res:
        assert r.kind == kind
        out = r.mesh
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a single component too
            validate_mesh(out)
        # Returned in the input's scale: area within a factor 2 (holes remove some, noise adds some).
        assert 0.5 < total_area(out) / total_area(mesh) < 2.0
        assert r.p2p_to_input.shape == (out.n_vertices,)
        assert r.p2p_to_input.min() >= 0 and r.p2p_to_input.max() < mesh.n_vertices
        assert set(r.landmarks) == set(lms) == set(r.kept)
        for key, lm in lms.items():
            kept, new = r.kept[key], r.landmarks[key]
            assert kept.shape == lm.shape and kept.dtype == bool
            assert new.shape == (int(kept.sum()),)
            assert new.min() >= 0 and new.max() < out.n_vertices  # every kept landmark is a real vertex
            full = r.full_landmarks(key)
            assert np.array_equal(full[kept], new) and np.all(full[~kept] == -1)
            if kind in NOISE_ONLY:
                # Same vertex set: the identity map sends every landmark onto its ground truth
                # (error 0 at every landmark, the metric's floor).
                assert kept.all() and np.array_equal(new, lm)
                assert np.array_equal(r.p2p_to_input, np.arange(mesh.n_vertices))
                assert np.array_equal(out.faces, mesh.faces)
            elif kind in SUBSET:
                # Vertices are input vertices: a kept landmark sits exactly where it was, and a
                # landmark is dropped exactly when its vertex was removed.
                assert np.array_equal(r.p2p_to_input[new], lm[kept])
                np.testing.assert_array_equal(out.vertices[new], mesh.vertices[lm[kept]])
                assert np.array_equal(kept, np.isin(lm, r.p2p_to_input))
            else:  # sampling: a new vertex set, landmarks moved to the nearest new vertex
                assert kept.all()
                edge = mean_edge_length(out.vertices, out.faces)
                moved = np.linalg.norm(out.vertices[new] - mesh.vertices[lm], axis=1)
                assert moved.max() < 1.5 * edge
    if kind in SUBSET:
        assert not res[-1].kept["direct"].all()  # the strongest level drops some landmarks


def test_noise_is_scale_free(ellipsoid):
    lms = {"direct": np.arange(10)}
    scaled = Mesh(ellipsoid.vertices * 1000.0 - 7.0, ellipsoid.faces, "big")
    for kind in ("noise", "holes"):
        a = P.perturb(ellipsoid, lms, kind, 4, 5)
        b = P.perturb(scaled, lms, kind, 4, 5)
        assert np.array_equal(a.mesh.faces, b.mesh.faces)
        np.testing.assert_allclose(b.mesh.vertices, a.mesh.vertices * 1000.0 - 7.0, rtol=1e-9, atol=1e-6)
        assert b.distortion == pytest.approx(a.distortion, rel=1e-6)
    # Gaussian noise of NOISE_SIGMA[l] mean edge lengths, in the input's units.
    r = P.perturb(scaled, lms, "noise", 5, 0)
    edge = mean_edge_length(scaled.vertices, scaled.faces)
    sigma = np.std(r.mesh.vertices - scaled.vertices)
    assert sigma == pytest.approx(P.NOISE_SIGMA[4] * edge, rel=0.05)


def test_holes_open_boundaries(runs):
    mesh, _, res = runs["holes"]
    assert len(P.boundary_edges(mesh)) == 0
    for r in res:
        loops = P.boundary_loops(r.mesh)
        n = len(r.params["centres"])
        assert n == 3 and len(loops) == n  # one simple rim per hole
        assert len(P.boundary_edges(r.mesh)) == sum(len(l) for l in loops) > 0
        assert _euler(r.mesh) == 2 - n  # a sphere with n discs removed
    radii = [r.params["radius_unit"] for r in res]
    assert radii == sorted(radii) and [r.mesh.n_vertices for r in res] == sorted(r.mesh.n_vertices for r in res)[::-1]


def test_micro_holes_are_many_and_tiny(runs):
    mesh, _, res = runs["micro_holes"]
    counts = [r.params["count"] for r in res]
    assert counts == sorted(counts) and counts[0] >= 3 and counts[-1] > counts[0]
    for r in res:
        loops = P.boundary_loops(r.mesh)
        assert len(loops) == r.params["count"]
        assert max(len(l) for l in loops) <= 8  # a one-vertex hole: its rim is that vertex's ring
        assert r.mesh.n_vertices == mesh.n_vertices - r.params["count"]
        assert _euler(r.mesh) == 2 - r.params["count"]


def test_shortcut_adds_a_handle(runs):
    mesh, _, res = runs["topology"]
    assert _euler(mesh) == 2
    for r in res:
        out = r.mesh
        assert _euler(out) == 0  # genus 0 -> genus 1
        assert len(P.boundary_edges(out)) == 0  # the tube closes both cuts
        f = out.faces
        half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        assert len(np.unique(half, axis=0)) == len(half)  # consistently oriented
        assert r.params["tube_faces"] > 0
        # The tube spans the tips' gap: its faces are no longer than a few gaps.
        tube = f[-r.params["tube_faces"]:]
        span = np.linalg.norm(out.vertices[tube] - out.vertices[tube].mean(1, keepdims=True), axis=2).max()
        assert span < 3 * r.params["gap_unit"] * np.sqrt(total_area(mesh))


def test_shortcut_rejects_convex_shapes(ellipsoid):
    with pytest.raises(DfmError, match="no two surface regions"):
        P.perturb(ellipsoid, {}, "topology", 1, 0)


def test_resampling_changes_vertices_and_connectivity(runs):
    mesh, _, res = runs["sampling"]
    for level, r in zip(P.LEVELS, res):
        removed = P.SAMPLING_REMOVED[level - 1]
        assert r.mesh.n_vertices == pytest.approx(mesh.n_vertices * (1 - removed), abs=2)
        # No output vertex is an input vertex, yet all lie on the input surface.
        d, _, _ = P.closest_points(mesh, r.mesh.vertices)
        diag = np.ptp(mesh.vertices, axis=0).max()
        assert d.max() < 1e-9 * diag
        assert np.min(np.linalg.norm(r.mesh.vertices - mesh.vertices[r.p2p_to_input], axis=1)) > 0


def test_boundary_edges_and_closest_points():
    tri = Mesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]]), "tri")
    be = P.boundary_edges(tri)
    assert {tuple(e) for e in be.tolist()} == {(0, 1), (1, 2), (2, 0)}
    assert [l.tolist() for l in P.boundary_loops(tri)] == [[0, 1, 2]]
    q = np.array([[0.2, 0.2, 0.5], [2.0, 0.0, 0.0], [-1.0, -1.0, 0.0], [1.0, 1.0, 0.0]])
    d, pt, face = P.closest_points(tri, q)
    np.testing.assert_allclose(pt, [[0.2, 0.2, 0], [1, 0, 0], [0, 0, 0], [0.5, 0.5, 0]], atol=1e-12)
    np.testing.assert_allclose(d, [0.5, 1.0, np.sqrt(2), np.sqrt(0.5)], atol=1e-12)
    assert np.all(face == 0)


def test_record_is_immutable(runs):
    r = runs["holes"][2][0]
    with pytest.raises(Exception):
        r.distortion = 0.0
    with pytest.raises(Exception):
        r.landmarks["direct"][0] = 1
    with pytest.raises(Exception):
        r.kept["direct"] = np.zeros(3, bool)
    with pytest.raises(Exception):
        r.mesh.vertices[0, 0] = 1.0


@pytest.mark.realdata
def test_faust_shape_ground_truth(faust_root):
    base = os.path.join(faust_root, "vtx_5k")
    mesh = load_mesh(os.path.join(base, "tr_reg_080.off"))
    lms = {
        "direct": np.loadtxt(os.path.join(base, "corres", "tr_reg_080.vts"), dtype=np.int64) - 1,
        "sym": np.loadtxt(os.path.join(base, "corres", "tr_reg_080.sym.vts"), dtype=np.int64) - 1,
    }
    for kind in ("holes", "sampling", "topology"):
        r = P.perturb(mesh, lms, kind, 3, 0)
        validate_mesh(r.mesh)
        for key, lm in lms.items():
            assert r.kept[key].shape == (5000,)
            new = r.landmarks[key]
            assert new.min() >= 0 and new.max() < r.mesh.n_vertices
            # Carried landmarks stay where they were (within a few edges for re-sampling).
            gap = np.linalg.norm(r.mesh.vertices[new] - mesh.vertices[lm[r.kept[key]]], axis=1)
            assert gap.max() < 0.05
        if kind == "holes":
            assert 0.6 < r.kept["direct"].mean() < 1.0
        if kind == "topology":  # FAUST_r hands rest near the thighs
            assert P.euler_characteristic(r.mesh) == 0


def test_cached_round_trip(runs, fresh_cache):
    mesh, lms, res = runs["holes"]
    a = P.perturb_cached(mesh, lms, "holes", 2, 0)
    b = P.perturb_cached(mesh, lms, "holes", 2, 0)  # read back from the cache
    assert _same(a, res[1]) and _same(b, res[1])
    assert np.array_equal(b.p2p_to_input, res[1].p2p_to_input)
    assert np.array_equal(b.params["centres"], res[1].params["centres"]) and b.kind == "holes" and b.level == 2
    folder = os.path.join(fresh_cache, "perturb")
    assert len(os.listdir(folder)) == 1
    P.perturb_cached(mesh, lms, "holes", 2, 1)  # another seed, another entry
    assert len(os.listdir(folder)) == 2
