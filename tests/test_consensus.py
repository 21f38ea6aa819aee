"""dfmjax.consensus: the medoid of the routes through a collection repairs outlying maps and
leaves maps the routes agree with unchanged."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from dfmjax.consensus import consensus_candidates, consensus_maps, medoid_map


def _collection(n_shapes=4, seed=0):
    """Copies of a mirror-symmetric icosphere with their vertices shuffled differently, and
    the true direct / symmetric / self-symmetry maps between them."""
    ico = trimesh.creation.icosphere(subdivisions=2)
    v = np.asarray(ico.vertices)
    dist, refl = cKDTree(v).query(v * np.array([-1.0, 1.0, 1.0]))  # x -> -x
    assert dist.max() < 1e-9 and not np.all(refl == np.arange(len(v)))
    rng = np.random.default_rng(seed)
    perms = [rng.permutation(len(v)) for _ in range(n_shapes)]  # shape i's vertex j is original perms[i][j]
    inv = [np.argsort(p) for p in perms]
    names = [f"s{i}" for i in range(n_shapes)]
    xyz = {names[i]: v[perms[i]] for i in range(n_shapes)}
    direct = {(names[i], names[j]): inv[j][perms[i]] for i in range(n_shapes) for j in range(n_shapes) if i != j}
    symmetric = {(names[i], names[j]): inv[j][refl[perms[i]]]
                 for i in range(n_shapes) for j in range(n_shapes) if i != j}
    self_maps = {names[i]: inv[i][refl[perms[i]]] for i in range(n_shapes)}
    return names, direct, symmetric, self_maps, xyz


def _corrupt(p2p, rng, frac=0.3):
    p = p2p.copy()
    idx = rng.choice(len(p), int(frac * len(p)), replace=False)
    p[idx] = rng.integers(0, len(p), len(idx))
    return p


def test_every_route_of_a_correct_collection_lands_on_the_true_map():
    """Each composition (map directions, order of application) checked on its own: with
    shuffled vertex orders a route composed the wrong way round misses."""
    names, D, Y, S, xyz = _collection()
    d_c, y_c, s_c = consensus_candidates(names, D, Y, S)
    assert [len(c) for c in (d_c[("s0", "s1")], y_c[("s0", "s1")], s_c["s0"])] == [3, 7, 10]
    for truth, routes in ((D, d_c), (Y, y_c), (S, s_c)):
        assert set(routes) == set(truth)
        for key, cands in routes.items():
            for i, c in enumerate(cands):
                np.testing.assert_array_equal(c, truth[key], err_msg=f"{key}, route {i}")


def test_consensus_repairs_one_corrupted_map_of_each_kind_and_keeps_the_rest():
    names, D, Y, S, xyz = _collection()
    rng = np.random.default_rng(1)
    Dc, Yc, Sc = dict(D), dict(Y), dict(S)
    Dc[("s0", "s1")] = _corrupt(D[("s0", "s1")], rng)
    Yc[("s2", "s3")] = _corrupt(Y[("s2", "s3")], rng)
    Sc["s1"] = _corrupt(S["s1"], rng)
    assert (Dc[("s0", "s1")] != D[("s0", "s1")]).mean() > 0.2
    d2, y2, s2 = consensus_maps(names, Dc, Yc, Sc, xyz)
    assert set(d2) == set(D) and set(y2) == set(Y) and set(s2) == set(S)
    for key in D:
        np.testing.assert_array_equal(d2[key], D[key], err_msg=f"direct {key}")
        np.testing.assert_array_equal(y2[key], Y[key], err_msg=f"symmetric {key}")
    for a in S:
        np.testing.assert_array_equal(s2[a], S[a], err_msg=f"self {a}")


def test_medoid_keeps_the_first_candidate_on_ties_and_follows_a_majority():
    xyz = np.arange(30, dtype=float)[:, None] * np.array([1.0, 0.0, 0.0])
    p, q = np.array([0, 5, 9]), np.array([20, 25, 29])
    np.testing.assert_array_equal(medoid_map(np.stack([p, q]), xyz), p)  # two candidates: a tie
    np.testing.assert_array_equal(medoid_map(np.stack([p, q, q]), xyz), q)
    np.testing.assert_array_equal(medoid_map(np.stack([p, q, q]), xyz, chunk=2), q)  # blocks agree


def test_consensus_refuses_an_incomplete_collection():
    names, D, Y, S, xyz = _collection(3)
    del D[("s2", "s0")]
    with pytest.raises(ValueError, match="missing direct"):
        consensus_maps(names, D, Y, S, xyz)
