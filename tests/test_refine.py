"""dfmjax.refine and the refinement options of dfmjax.zoomout, on a mirror-symmetric blob
(its exact reflection is a vertex permutation) and a vertex-permuted copy of it."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial import cKDTree

from dfmjax import zoomout as zo
from dfmjax.fmaps import SixMaps
from dfmjax.mesh import Mesh
from dfmjax.pointmaps import fmap_from_p2p
from dfmjax.refine import RefineConfig, refine_six
from dfmjax.spectral import laplacian_basis
from dfmjax.surface import farthest_point_sample

K0, K_END = 12, 30


@pytest.fixture(scope="module")
def blob():
    """A bumpy ellipsoid symmetric under x -> -x (642 vertices), its mirror map, a permuted copy."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    v = s.vertices * np.array([1.0, 0.8, 0.6])
    v = v * (1.0 + 0.15 * np.sin(3 * v[:, [0]] ** 2 + 1.0) * np.cos(2 * v[:, [1]]) + 0.1 * v[:, [2]] ** 2)
    mirror_pts = v * np.array([-1.0, 1.0, 1.0])
    d, mir = cKDTree(v).query(mirror_pts)
    assert d.max() < 1e-9 and np.any(mir != np.arange(len(v)))  # an exact vertex permutation
    basis = laplacian_basis(Mesh(v, s.faces, "mirror-blob"), K_END, use_cache=False)
    rng = np.random.default_rng(5)
    n = len(v)
    perm = rng.permutation(n)  # vertex y of b is vertex perm[y] of a
    inv = np.argsort(perm)
    ev_a, m_a = basis.evecs.astype(np.float32), basis.mass.astype(np.float32)
    ev_b, m_b = ev_a[perm], m_a[perm]
    gt = {"direct_ab": inv, "self_a": mir, "self_b": inv[mir[perm]], "symmetric_ab": inv[mir]}
    return dict(v=v, ev_a=ev_a, ev_b=ev_b, m_a=m_a, m_b=m_b, perm=perm, gt=gt, n=n, rng=rng)


def _fmap(p2p_xy, ev_x, ev_y, m_x, k=K0):
    """The (k, k) functional map y -> x of the point map x -> y (p2p_xy: vertex of y per vertex of x)."""
    return np.asarray(fmap_from_p2p(jnp.asarray(p2p_xy), ev_y[:, :k], ev_x[:, :k], jnp.asarray(m_x)))


def _noisy(C, rng, s=0.12):
    return C + s * rng.standard_normal(C.shape).astype(np.float32)


def _shapes(b):
    ones = np.ones(b["n"], np.float32)
    return {"a": {"evecs": b["ev_a"], "mask": ones, "mass": b["m_a"]},
            "b": {"evecs": b["ev_b"], "mask": ones, "mass": b["m_b"]}}


def test_involutive_zoomout_refits_symmetric_maps_and_finds_the_mirror(blob):
    # on the exactly symmetric blob, ZoomOut converges to the mirror (whose C is symmetric anyway)
    C0 = _noisy(_fmap(blob["gt"]["self_a"], blob["ev_a"], blob["ev_a"], blob["m_a"]), blob["rng"])
    _, p2p_inv = zo.zoomout(C0, blob["ev_a"], blob["ev_a"], k_end=K_END, mass_b=blob["m_a"], involutive=True)
    assert np.mean(np.asarray(p2p_inv) == blob["gt"]["self_a"]) > 0.95
    # on a slightly asymmetric copy the free refits are not symmetric, the involutive ones are
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    v = blob["v"] + 0.02 * np.random.default_rng(8).standard_normal(blob["v"].shape)
    basis = laplacian_basis(Mesh(v, s.faces, "asym-blob"), K_END, use_cache=False)
    ev, m = basis.evecs.astype(np.float32), basis.mass.astype(np.float32)
    C0 = _noisy(_fmap(blob["gt"]["self_a"], ev, ev, m), blob["rng"])
    C_inv, p_inv = zo.zoomout(C0, ev, ev, k_end=K_END, mass_b=m, involutive=True)
    C_free, p_free = zo.zoomout(C0, ev, ev, k_end=K_END, mass_b=m)
    C_inv, C_free = np.asarray(C_inv), np.asarray(C_free)
    np.testing.assert_allclose(C_inv, C_inv.T, atol=1e-6)
    assert np.abs(C_free - C_free.T).max() > 1e-3
    assert np.mean(np.asarray(p_inv) == blob["gt"]["self_a"]) > 0.8
    with pytest.raises(ValueError, match="self map"):
        zo.zoomout(C0[:, :-1], ev, ev, k_end=K_END, involutive=True)


def test_sampled_zoomout_recovers_the_map_from_part_of_the_vertices(blob):
    gt = blob["gt"]["direct_ab"]  # vertex of b per vertex of a: from C_ba
    C0 = _noisy(_fmap(gt, blob["ev_a"], blob["ev_b"], blob["m_a"]), blob["rng"])
    sb = farthest_point_sample(blob["v"][blob["perm"]], 400)
    sa = farthest_point_sample(blob["v"], 400)
    assert len(set(sa.tolist())) == 400
    _, p2p = zo.zoomout(C0, blob["ev_b"], blob["ev_a"], k_end=K_END, samples_a=sb, samples_b=sa)
    p2p = np.asarray(p2p)
    assert p2p.shape == (blob["n"],) and np.mean(p2p == gt) > 0.9
    with pytest.raises(ValueError, match="both"):
        zo.zoomout(C0, blob["ev_b"], blob["ev_a"], k_end=K_END, samples_a=sb)


def test_symmetric_maps_composed_from_the_refined_direct_and_self_maps(blob):
    gt, rng = blob["gt"], blob["rng"]
    ev_a, ev_b, m_a, m_b = blob["ev_a"], blob["ev_b"], blob["m_a"], blob["m_b"]
    direct_nm = _noisy(_fmap(gt["direct_ab"], ev_a, ev_b, m_a), rng)
    self_m = _noisy(_fmap(gt["self_a"], ev_a, ev_a, m_a), rng)
    self_n = _noisy(_fmap(gt["self_b"], ev_b, ev_b, m_b), rng)
    garbage = rng.standard_normal((K0, K0)).astype(np.float32)  # a useless symmetric estimate
    maps = SixMaps(direct_nm.T, direct_nm, garbage, garbage, self_m, self_n)
    which = ["symmetric_ab", "direct_ab", "self_a"]
    acc = {}
    for mode in ("zoomout", "direct_then_self", "self_then_direct"):
        out = refine_six(maps, _shapes(blob), which, RefineConfig(k_end=K_END, symmetric=mode))
        acc[mode] = {w: float(np.mean(np.asarray(out[w]) == gt[w])) for w in which}
        assert acc[mode]["direct_ab"] > 0.95 and acc[mode]["self_a"] > 0.95
    assert acc["zoomout"]["symmetric_ab"] < 0.5  # refined from garbage: not the map
    assert acc["direct_then_self"]["symmetric_ab"] > 0.9 and acc["self_then_direct"]["symmetric_ab"] > 0.9


def test_self_pair_consensus_repairs_a_self_map_through_the_partner(blob):
    """RefineConfig(pair_consensus=("self",)): a self map refined from garbage is re-chosen as the
    medoid of itself and the two round trips through the partner (direct_ba o symmetric_ab and
    symmetric_ba o direct_ab), which agree when the pair's maps are good; the other maps stay."""
    gt, rng = blob["gt"], blob["rng"]
    ev_a, ev_b, m_a, m_b = blob["ev_a"], blob["ev_b"], blob["m_a"], blob["m_b"]
    mir, perm = gt["self_a"], blob["perm"]
    direct_ba, symmetric_ba = perm, mir[perm]  # vertex y of b is vertex perm[y] of a
    maps = SixMaps(_noisy(_fmap(direct_ba, ev_b, ev_a, m_b), rng), _noisy(_fmap(gt["direct_ab"], ev_a, ev_b, m_a), rng),
                   _noisy(_fmap(symmetric_ba, ev_b, ev_a, m_b), rng),
                   _noisy(_fmap(gt["symmetric_ab"], ev_a, ev_b, m_a), rng),
                   rng.standard_normal((K0, K0)).astype(np.float32),
                   _noisy(_fmap(gt["self_b"], ev_b, ev_b, m_b), rng))
    which = ["self_a", "self_b", "direct_ab", "symmetric_ab"]
    sh = _shapes(blob)
    sh["a"]["xyz"], sh["b"]["xyz"] = blob["v"], blob["v"][perm]
    plain = refine_six(maps, sh, which, RefineConfig(k_end=K_END))
    cons = refine_six(maps, sh, which, RefineConfig(k_end=K_END, pair_consensus=("self",)))
    assert float(np.mean(np.asarray(plain["self_a"]) == mir)) < 0.5
    assert float(np.mean(np.asarray(cons["self_a"]) == mir)) > 0.9
    assert float(np.mean(np.asarray(cons["self_b"]) == gt["self_b"])) > 0.9  # a good one stays good
    for w in ("direct_ab", "symmetric_ab"):
        np.testing.assert_array_equal(np.asarray(cons[w]), np.asarray(plain[w]))


def test_pair_consensus_repairs_the_symmetric_map_from_the_pairs_own_routes(blob):
    """RefineConfig(pair_consensus=("symmetric",)): a symmetric map refined from garbage is
    re-chosen as the medoid of itself and its two routes through the (good) direct and self
    maps, which agree; the other maps are ZoomOut's own. The settings are validated."""
    gt, rng = blob["gt"], blob["rng"]
    ev_a, ev_b, m_a, m_b = blob["ev_a"], blob["ev_b"], blob["m_a"], blob["m_b"]
    direct_nm = _noisy(_fmap(gt["direct_ab"], ev_a, ev_b, m_a), rng)
    self_m = _noisy(_fmap(gt["self_a"], ev_a, ev_a, m_a), rng)
    self_n = _noisy(_fmap(gt["self_b"], ev_b, ev_b, m_b), rng)
    garbage = rng.standard_normal((K0, K0)).astype(np.float32)
    maps = SixMaps(direct_nm.T, direct_nm, garbage, garbage, self_m, self_n)
    which = ["symmetric_ab", "direct_ab", "self_a"]
    sh = _shapes(blob)
    plain = refine_six(maps, sh, which, RefineConfig(k_end=K_END))
    with pytest.raises(ValueError, match="vertex positions"):
        refine_six(maps, sh, which, RefineConfig(k_end=K_END, pair_consensus=("symmetric",)))
    sh["a"]["xyz"], sh["b"]["xyz"] = blob["v"], blob["v"][blob["perm"]]
    cons = refine_six(maps, sh, which, RefineConfig(k_end=K_END, pair_consensus=("symmetric",)))
    acc = {w: float(np.mean(np.asarray(cons[w]) == gt[w])) for w in which}
    assert float(np.mean(np.asarray(plain["symmetric_ab"]) == gt["symmetric_ab"])) < 0.5
    assert acc["symmetric_ab"] > 0.9, acc
    for w in ("direct_ab", "self_a"):
        np.testing.assert_array_equal(np.asarray(cons[w]), np.asarray(plain[w]))
    assert RefineConfig(pair_consensus=("symmetric",)).record()["pair_consensus"] == ["symmetric"]
    assert "pair_consensus" not in RefineConfig().record()  # old records keep their keys
    for bad in (dict(pair_consensus="symmetric"), dict(pair_consensus=("mirror",)),
                dict(pair_consensus=("symmetric",), symmetric="direct_then_self")):
        with pytest.raises(ValueError):
            RefineConfig(**bad)


def test_zoomout_from_the_leading_block_of_a_larger_map(blob):
    """RefineConfig(k_start=k): ZoomOut starts from each network map's leading k x k block, as
    if the network had given that block; larger than the map is refused."""
    gt, rng = blob["gt"], blob["rng"]
    ev_a, ev_b, m_a = blob["ev_a"], blob["ev_b"], blob["m_a"]
    direct_nm = _noisy(_fmap(gt["direct_ab"], ev_a, ev_b, m_a, k=16), rng)
    eye = np.eye(16, dtype=np.float32)
    big = SixMaps(direct_nm.T, direct_nm, eye, eye, eye, eye)
    cut = SixMaps(*(np.asarray(x)[:K0, :K0] for x in big))
    a = refine_six(big, _shapes(blob), ["direct_ab"], RefineConfig(k_end=K_END, step=3, k_start=K0))
    b = refine_six(cut, _shapes(blob), ["direct_ab"], RefineConfig(k_end=K_END, step=3))
    np.testing.assert_array_equal(np.asarray(a["direct_ab"]), np.asarray(b["direct_ab"]))
    assert float(np.mean(np.asarray(a["direct_ab"]) == gt["direct_ab"])) > 0.9
    with pytest.raises(ValueError, match="exceeds"):
        refine_six(big, _shapes(blob), ["direct_ab"], RefineConfig(k_end=K_END, k_start=20))
    with pytest.raises(ValueError, match="k_start"):
        RefineConfig(k_end=30, k_start=40)
    assert "k_start" not in RefineConfig().record() and RefineConfig(k_start=20).record()["k_start"] == 20


def test_refine_config_refuses_bad_settings():
    with pytest.raises(ValueError, match="symmetric must be one of"):
        RefineConfig(symmetric="both")
    with pytest.raises(ValueError):
        RefineConfig(n_samples=-1)
    with pytest.raises(ValueError):
        RefineConfig(step=0)


def test_farthest_point_sample_spreads_points():
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.normal(0, 0.01, (500, 3)), [[5.0, 0, 0], [-5.0, 0, 0]]])
    idx = farthest_point_sample(pts, 3)
    assert set(idx.tolist()[1:]) == {500, 501} or 500 in idx and 501 in idx
    np.testing.assert_array_equal(farthest_point_sample(pts, 10_000), np.arange(len(pts)))


def test_bijective_zoomout_refines_a_map_and_its_inverse(blob):
    gt, rng = blob["gt"], blob["rng"]
    ev_a, ev_b, m_a, m_b = blob["ev_a"], blob["ev_b"], blob["m_a"], blob["m_b"]
    C_ba = _noisy(_fmap(gt["direct_ab"], ev_a, ev_b, m_a), rng)  # functions on b -> a, from p2p_ab
    C_ab = _noisy(_fmap(np.argsort(gt["direct_ab"]), ev_b, ev_a, m_b), rng)
    Cab, Cba, p2p_ba, p2p_ab = zo.zoomout_bijective(C_ab, C_ba, ev_a, ev_b, m_a, m_b, k_end=K_END)
    assert np.mean(np.asarray(p2p_ab) == gt["direct_ab"]) > 0.95
    assert np.mean(np.asarray(p2p_ba) == np.argsort(gt["direct_ab"])) > 0.95
    maps = SixMaps(C_ab, C_ba, C_ab, C_ba, _noisy(_fmap(gt["self_a"], ev_a, ev_a, m_a), rng),
                   _noisy(_fmap(gt["self_b"], ev_b, ev_b, m_b), rng))
    out = refine_six(maps, _shapes(blob), ["direct_ab", "self_a", "self_b"], RefineConfig(k_end=K_END, bijective=True))
    for w in ("direct_ab", "self_a", "self_b"):
        assert np.mean(np.asarray(out[w]) == gt[w]) > 0.95, w
    with pytest.raises(ValueError, match="square"):
        zo.zoomout_bijective(C_ab[:, :-1], C_ba, ev_a, ev_b, m_a, m_b, k_end=K_END)
    with pytest.raises(ValueError, match="bijective"):
        RefineConfig(bijective=True, n_samples=100)


def test_matcher_keeps_its_refinements_step_unless_told_otherwise():
    """Matcher.FAST's 5 eigenfunctions a step reach ZoomOut (the default refinement is the
    paper's step 1); k_refine / zoomout_step that disagree with a given refinement are an error."""
    from dfmjax.inference import Matcher
    from dfmjax.model import ModelConfig

    model = ModelConfig()
    fast = Matcher(model, {}, refinement=Matcher.FAST)
    assert (fast.refinement.step, fast.refinement.n_samples, fast.zoomout_step) == (5, 2000, 5)
    with pytest.raises(ValueError, match="zoomout_step=2 disagrees"):  # never a silent override
        Matcher(model, {}, refinement=Matcher.FAST, zoomout_step=2)
    with pytest.raises(ValueError, match="k_refine=150 disagrees"):
        Matcher(model, {}, k_refine=150, refinement=RefineConfig(k_end=100))
    assert Matcher(model, {}, refinement=RefineConfig(k_end=150)).k_refine == 150
    plain = Matcher(model, {}, k_refine=80)
    assert (plain.refinement.step, plain.refinement.k_end, plain.refinement.n_samples) == (1, 80, 0)
    guided = Matcher(model, {}, refinement=Matcher.GUIDED)  # the validated faust_wks_point refinement
    assert guided.refinement == RefineConfig(k_end=100, step=5, feature_weight=0.5, self_feature_weight=1.0,
                                             involutive_self=True, pair_consensus=("symmetric",))


def test_feature_guided_zoomout(blob):
    """Zero guides leave ZoomOut as it is; informative guides repair a map plain ZoomOut
    cannot; in refine_six the symmetric and self maps compare the target's features with
    their halves swapped (so [xyz, mirrored xyz] features give the mirror, not the identity).

    The starts are deterministic: the direct map starts from the exact functional map of the
    mirror correspondence, a fixed point of plain ZoomOut on this exactly symmetric blob, and
    the self map from the identity, another fixed point."""
    ev_a, ev_b, m_a, m_b, n = blob["ev_a"], blob["ev_b"], blob["m_a"], blob["m_b"], blob["n"]
    C_ba = _fmap(blob["gt"]["symmetric_ab"], ev_a, ev_b, m_a)  # the wrong (mirrored) correspondence
    plain = zo.zoomout(C_ba, ev_b, ev_a, k_end=K_END, mass_b=m_a)
    zero = zo.zoomout(C_ba, ev_b, ev_a, k_end=K_END, mass_b=m_a, guide_a=np.zeros((n, 3)), guide_b=np.zeros((n, 3)))
    np.testing.assert_array_equal(np.asarray(plain[1]), np.asarray(zero[1]))
    np.testing.assert_allclose(np.asarray(plain[0]), np.asarray(zero[0]), atol=1e-6)
    xyz_a = blob["v"].astype(np.float32)
    xyz_b = xyz_a[blob["perm"]]
    guided = zo.zoomout(C_ba, ev_b, ev_a, k_end=K_END, mass_b=m_a, guide_a=10 * xyz_b, guide_b=10 * xyz_a)
    assert np.mean(np.asarray(plain[1]) == blob["gt"]["direct_ab"]) < 0.2  # plain ZoomOut keeps the mirror
    assert np.mean(np.asarray(guided[1]) == blob["gt"]["direct_ab"]) > 0.99
    with pytest.raises(ValueError, match="both guide_a and guide_b"):
        zo.zoomout(C_ba, ev_b, ev_a, k_end=K_END, guide_a=xyz_b)

    mirror = np.array([-1.0, 1.0, 1.0], np.float32)
    shapes = _shapes(blob)
    shapes["a"]["features"] = np.concatenate([xyz_a, xyz_a * mirror], 1)
    shapes["b"]["features"] = np.concatenate([xyz_b, xyz_b * mirror], 1)
    C_aa = _fmap(np.arange(n), ev_a, ev_a, m_a)  # starts at the identity
    maps = SixMaps(*(jnp.asarray(C) for C in (C_ba.T, C_ba, C_ba.T, C_ba, C_aa, C_aa)))
    out = refine_six(maps, shapes, ["direct_ab", "self_a"], RefineConfig(k_end=K_END, feature_weight=3.0))
    assert np.mean(np.asarray(out["direct_ab"]) == blob["gt"]["direct_ab"]) > 0.99
    assert np.mean(np.asarray(out["self_a"]) == blob["gt"]["self_a"]) > 0.99
    # the self maps' own weight: guided alone (the direct map stays plain ZoomOut's mirror), or
    # left unguided while the direct map is guided (the self map stays the identity)
    only_self = refine_six(maps, shapes, ["direct_ab", "self_a"],
                           RefineConfig(k_end=K_END, feature_weight=0.0, self_feature_weight=3.0))
    assert np.mean(np.asarray(only_self["self_a"]) == blob["gt"]["self_a"]) > 0.99
    assert np.mean(np.asarray(only_self["direct_ab"]) == blob["gt"]["direct_ab"]) < 0.2
    only_direct = refine_six(maps, shapes, ["direct_ab", "self_a"],
                             RefineConfig(k_end=K_END, feature_weight=3.0, self_feature_weight=0.0))
    assert np.mean(np.asarray(only_direct["direct_ab"]) == blob["gt"]["direct_ab"]) > 0.99
    assert np.mean(np.asarray(only_direct["self_a"]) == np.arange(n)) > 0.99
    assert RefineConfig(feature_weight=0.0, self_feature_weight=3.0).guided
    assert "self_feature_weight" not in RefineConfig(feature_weight=0.5).record()  # old records keep their keys
    with pytest.raises(ValueError, match="feature_weight"):
        RefineConfig(feature_weight=0.5, bijective=True)
    with pytest.raises(ValueError, match="self_feature_weight"):
        RefineConfig(self_feature_weight=-1.0)
