"""The test-time rotation search (dfmjax.alignment)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dfmjax import synthetic
from dfmjax.alignment import (
    AlignConfig,
    RotatedDataset,
    _features,
    _scorer,
    align_meshes,
    global_candidates,
    rotate_mesh,
    rotation_angle_deg,
    search_rotation,
    signed_permutations,
)
from dfmjax.batching import bank_from_meshes
from dfmjax.datasets import ShapeDataset
from dfmjax.errors import DfmError
from dfmjax.model import ModelConfig, init_params
from dfmjax.unsupervised import orientation_tensor

TINY_XYZ = ModelConfig(
    backbone="diffusionnet",
    backbone_cfg=(("preset", "cpu"), ("input", "xyz"), ("width", 24), ("n_blocks", 2), ("out_dim", 32), ("k_eig", 48)),
    k=20,
)


def _angle(a, b):
    return float(np.degrees(Rotation.from_matrix(np.asarray(a) @ np.asarray(b).T).magnitude()))


def test_signed_permutations_are_the_24_rotations_of_the_cube():
    p = signed_permutations()
    assert p.shape == (24, 3, 3)
    assert np.allclose(np.linalg.det(p), 1.0)
    assert np.allclose(np.einsum("cij,ckj->cik", p, p), np.eye(3))
    assert len({tuple(x.ravel()) for x in p}) == 24


def test_rotation_angle_is_the_angle_between_two_rotations():
    for seed in range(4):
        a, b = Rotation.random(random_state=seed).as_matrix(), Rotation.random(random_state=seed + 10).as_matrix()
        assert rotation_angle_deg(a, b) == pytest.approx(_angle(a, b), abs=1e-6)
    assert rotation_angle_deg(a, a) == pytest.approx(0.0, abs=1e-4)


def test_global_candidates_hold_the_inverse_of_any_rotation():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(2000, 3)) * np.array([3.0, 2.0, 1.0])  # distinct principal variances
    for seed in range(5):
        q = Rotation.random(random_state=seed).as_matrix()
        cands = global_candidates(ref @ q.T, ref)
        assert cands.shape == (25, 3, 3) and np.allclose(cands[-1], np.eye(3))
        assert min(_angle(c, q.T) for c in cands) < 1e-6


def test_rotate_mesh_turns_about_the_centroid_and_back(tmp_path):
    ds = ShapeDataset(synthetic.write_family(str(tmp_path / "fam"), n_train=1, n_test=1, n_subdiv=1))
    m = ds.mesh(ds.names[0])
    q = Rotation.random(random_state=1).as_matrix()
    r = rotate_mesh(m, q)
    assert np.allclose(r.vertices.mean(0), m.vertices.mean(0))
    assert not np.allclose(r.vertices, m.vertices)
    assert np.allclose(rotate_mesh(r, q.T).vertices, m.vertices, atol=1e-5)
    assert np.array_equal(r.faces, m.faces)
    view = RotatedDataset(ds, {ds.names[0]: q})
    assert np.allclose(view.mesh(ds.names[0]).vertices, r.vertices)
    assert np.allclose(view.mesh(ds.names[1]).vertices, ds.mesh(ds.names[1]).vertices)
    assert view.split("train") == ds.split("train")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    ds = ShapeDataset(synthetic.write_family(str(tmp_path_factory.mktemp("afam")), n_train=2, n_test=0, seed=5,
                                             n_subdiv=1))
    x, y = ds.mesh(ds.names[0]), ds.mesh(ds.names[1])
    q = Rotation.random(random_state=2).as_matrix()
    bank = bank_from_meshes([y, x, rotate_mesh(x, q)], TINY_XYZ, orient_fn=orientation_tensor)
    recs = [{k: jnp.asarray(v[i]) for k, v in bank.records.items()} for i in range(3)]
    params = init_params(jax.random.PRNGKey(0), TINY_XYZ, {k: v[0] for k, v in bank.records.items()})
    return dict(x=x, y=y, q=q, recs=recs, params=params)


def test_rotating_the_input_scores_the_same_as_rotating_the_mesh(tiny):
    """Only the xyz input changes under a rotation: scoring candidate q on x equals scoring the
    identity on x rotated by q and pre-processed from scratch (new tangent frames, same loss)."""
    ref, x, xq = tiny["recs"]
    params = tiny["params"]
    feats = _features(TINY_XYZ)(params, ref)
    score = _scorer(TINY_XYZ, ())
    key = jax.random.PRNGKey(0)
    rots = jnp.asarray(np.stack([tiny["q"], np.eye(3)]), jnp.float32)
    on_input = np.asarray(score(params, x, ref, feats, rots, key))
    on_mesh = np.asarray(score(params, xq, ref, feats, rots[::-1], key))
    assert on_input[0] == pytest.approx(on_mesh[0], rel=2e-3)
    assert not on_input[0] == pytest.approx(on_input[1], rel=2e-3)  # the loss does see the rotation


def test_search_never_increases_the_loss_and_checks_its_inputs(tiny):
    ref, x, _ = tiny["recs"]
    found = search_rotation(TINY_XYZ, tiny["params"], x, ref, AlignConfig(rounds_deg=(30.0, 10.0)))
    assert found.loss <= found.loss_identity + 1e-6
    assert len(found.losses) == 3 and all(b <= a + 1e-6 for a, b in zip(found.losses, found.losses[1:]))
    assert np.allclose(found.rotation @ found.rotation.T, np.eye(3), atol=1e-6)
    with pytest.raises(DfmError, match="rounds_deg"):
        AlignConfig(rounds_deg=(0.0,))
    with pytest.raises(DfmError, match="seed"):
        AlignConfig(seed=-1)
    wks = dataclasses.replace(TINY_XYZ, backbone_cfg=(("preset", "cpu"), ("input", "wks")))
    with pytest.raises(DfmError, match="nothing to align"):
        align_meshes(wks, tiny["params"], [tiny["x"]], tiny["y"])


def test_the_shipped_xyz_model_finds_a_rotated_human_upright(faust_root):
    """A FAUST_r person under a random rotation is brought back into the training frame by the
    global round alone: the principal-axes candidate the model's own loss picks is within
    20 degrees of the rotation's inverse (the frames of two people in different poses differ
    by some degrees; 20 is what an xyz model trained with small rotations tolerates)."""
    from dfmjax.checkpoint import load_params
    from dfmjax.pretrained import checkpoint_path

    cfg, params, _ = load_params(checkpoint_path("faust_xyz"))
    ds = ShapeDataset(faust_root)
    q = Rotation.random(random_state=7).as_matrix()
    found = align_meshes(cfg.model, params, [rotate_mesh(ds.mesh("tr_reg_081"), q)], ds.mesh("tr_reg_000"),
                         AlignConfig(rounds_deg=()))[0]
    assert _angle(found.rotation, q.T) < 20.0
    assert found.loss < found.loss_identity


def test_matcher_aligns_both_meshes_before_matching(tiny):
    from dfmjax.inference import Matcher

    m = Matcher(TINY_XYZ, tiny["params"], k_refine=0)
    xq = rotate_mesh(tiny["x"], tiny["q"])
    rotated, found = m.aligned([xq, tiny["y"]], tiny["y"], AlignConfig(rounds_deg=(10.0,)))
    assert [r.faces.shape for r in rotated] == [xq.faces.shape, tiny["y"].faces.shape]
    assert np.allclose(rotated[0].vertices, rotate_mesh(xq, found[0].rotation).vertices)
    assert all(a.loss <= a.loss_identity + 1e-6 for a in found)
    r = m.match(xq, tiny["y"], which=("direct_ab",), refine=False, align_to=tiny["y"])
    assert r.raw["direct_ab"].shape == (len(xq.vertices),)
    assert r.raw["direct_ab"].max() < len(tiny["y"].vertices)
