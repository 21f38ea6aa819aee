"""The unsupervised loss (dfmjax.unsupervised) and test-time adaptation (dfmjax.adapt).

Everything runs on a small generated family, copied without its ``corres/`` folder, so
a test that passes here shows that training and adaptation read no ground truth.
"""

import dataclasses
import json
import os
import shutil
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dfmjax import synthetic
from dfmjax.adapt import AdaptConfig, adapt, adapt_meshes
from dfmjax.batching import bank_from_meshes, build_bank
from dfmjax.datasets import ShapeDataset
from dfmjax.errors import DfmError
from dfmjax.fmaps import SixMaps
from dfmjax.inference import Matcher
from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig, train
from dfmjax.unsupervised import (
    TERMS,
    UnsupervisedConfig,
    bijectivity_loss,
    coupling_residual,
    consistency_loss,
    involution_loss,
    orientation_operators,
    orientation_residual,
    orientation_tensor,
    orthogonality_loss,
    pair_terms,
)

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

TINY_WKS = ModelConfig(
    backbone="diffusionnet",
    backbone_cfg=(("preset", "cpu"), ("input", "wks"), ("width", 24), ("n_blocks", 2), ("out_dim", 32), ("k_eig", 48)),
    k=20,
)
# the recipe the README recommends without labels: one network and its mirror image
TINY_WKS_MIRROR = dataclasses.replace(TINY_WKS, branches="mirror")


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("ufamily"))
    synthetic.write_family(root, n_train=4, n_test=2, seed=3, n_subdiv=1)
    return ShapeDataset(root)


@pytest.fixture(scope="module")
def unlabelled(family, tmp_path_factory):
    """The same family with every correspondence file removed (the empty corres/ folder stays)."""
    root = str(tmp_path_factory.mktemp("unlabelled"))
    shutil.copytree(family.root, root, dirs_exist_ok=True)
    corres = os.path.join(ShapeDataset(root).mesh_dir, "corres")
    for f in os.listdir(corres):
        os.remove(os.path.join(corres, f))
    ds = ShapeDataset(root)
    assert os.listdir(ds.corres_dir) == []
    return ds


# ----------------------------------------------------------------------------- terms


def _ideal_maps(k: int, seed: int = 0) -> SixMaps:
    """Six maps with every structural property: orthogonal direct maps, involutive self maps
    (reflections), symmetric = direct composed with a self map."""
    rng = np.random.default_rng(seed)
    q = np.linalg.qr(rng.normal(size=(k, k)))[0]
    u = np.linalg.qr(rng.normal(size=(k, k)))[0]
    r_m = u @ np.diag(np.where(np.arange(k) % 2, -1.0, 1.0)) @ u.T  # a reflection: r r = I
    d_mn = q
    r_n = d_mn @ r_m @ d_mn.T
    return SixMaps(*(jnp.asarray(x, jnp.float32) for x in
                     (d_mn, d_mn.T, d_mn @ r_m, d_mn.T @ r_n, r_m, r_n)))


def test_structural_terms_vanish_on_ideal_maps_only():
    k = 12
    d_mn, d_nm, s_mn, s_nm, c_m, c_n = maps = _ideal_maps(k)
    assert float(bijectivity_loss(d_mn, d_nm)) < 1e-8
    assert float(bijectivity_loss(s_mn, s_nm)) < 1e-8
    assert max(float(orthogonality_loss(c)) for c in maps) < 1e-8
    assert float(involution_loss(c_m)) < 1e-8 and float(involution_loss(c_n)) < 1e-8
    assert float(consistency_loss(maps)) < 1e-8
    # each term sees its own defect
    noise = 0.1 * jax.random.normal(jax.random.PRNGKey(0), (k, k))
    assert float(bijectivity_loss(d_mn + noise, d_nm)) > 1e-3
    assert float(orthogonality_loss(0.5 * d_mn)) > 0.3  # ||0.25 I - I||^2 / k = 0.5625
    assert float(involution_loss(c_m + noise)) > 1e-3
    assert float(consistency_loss(maps._replace(symmetric_mn=d_mn))) > 0.1
    # the zero map costs 1 against the identity (the normalisation the weights rely on)
    assert abs(float(orthogonality_loss(jnp.zeros((k, k)))) - 1.0) < 1e-6


def test_orientation_residual_tells_reflections_from_rotations(family):
    """On a bilaterally symmetric shape, the ground-truth self-symmetry map reverses the
    orientation of (symmetric) WKS descriptors and the identity preserves it."""
    from dfmjax.descriptors import wks

    k = 20
    name = family.split("train")[0]
    mesh, basis = family.mesh(name), family.basis(name, k)
    t = orientation_tensor(mesh, basis.evecs[:, :k], basis.mass)
    assert t.shape == (k, k, k)
    np.testing.assert_allclose(t, -np.swapaxes(t, 1, 2), atol=1e-6)  # antisymmetric in (l, j)
    desc = wks(basis, n_energies=16)  # (n, 16)
    desc_hat = jnp.asarray(basis.evecs[:, :k].T @ (basis.mass[:, None] * desc), jnp.float32)  # (k, 16)
    om = orientation_operators(jnp.asarray(t), desc_hat)
    c_self = jnp.asarray(family.gt_fmap(name, name, "self_symmetry", k), jnp.float32)
    eye = jnp.eye(k)
    rev_gt = float(orientation_residual(c_self, om, om, -1.0))
    pres_gt = float(orientation_residual(c_self, om, om, +1.0))
    rev_id = float(orientation_residual(eye, om, om, -1.0))
    print(f"self map: reversing {rev_gt:.3f}, preserving {pres_gt:.3f}; identity reversing {rev_id:.3f}")
    assert rev_gt < 0.5 < 1.5 < pres_gt
    assert rev_id > 1.9  # the identity carries orientation exactly as it is


def test_fast_forms_of_the_orientation_and_coupling_terms_equal_the_explicit_ones():
    """pair_terms computes the orientation term from Gram matrices and shares the coupling
    term's similarity matrices; both must equal the terms written out map by map with the
    explicit operators (orientation_operators / orientation_residual) and soft_point_map."""
    from dfmjax.unsupervised import _project, _sample, orientation_residual_from_tensors, soft_point_map

    rng = np.random.default_rng(3)
    P, k, D = 60, 6, 5
    f32 = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)  # noqa: E731

    def record():
        t = rng.normal(size=(k, k, k))
        return {"fm_evecs": f32(P, k), "fm_evals": jnp.asarray(np.sort(rng.uniform(0, 5, k)), jnp.float32),
                "mask": jnp.ones(P, jnp.float32), "fm_orient": jnp.asarray(t - np.swapaxes(t, 1, 2), jnp.float32)}

    rec_m, rec_n = record(), record()
    feats_m, feats_n = (f32(P, D), f32(P, D)), (f32(P, D), f32(P, D))
    cfg = UnsupervisedConfig(n_samples=17, temperature=0.3)
    key = jax.random.PRNGKey(5)
    maps, terms = pair_terms(feats_m, feats_n, rec_m, rec_n, k, 1e-3, cfg, key)
    d_mn, d_nm, s_mn, s_nm, c_m, c_n = maps

    F1, F2 = (_project(f, rec_m, k) for f in feats_m)
    G1, G2 = (_project(g, rec_n, k) for g in feats_n)
    t_m, t_n = rec_m["fm_orient"], rec_n["fm_orient"]
    ops = lambda t, a, b: jnp.concatenate([orientation_operators(t, a), orientation_operators(t, b)], axis=0)  # noqa: E731
    ref_orient = (orientation_residual(d_mn, ops(t_m, F1, F2), ops(t_n, G1, G2), +1.0)
                  + orientation_residual(d_nm, ops(t_n, G1, G2), ops(t_m, F1, F2), +1.0)
                  + orientation_residual(s_mn, ops(t_m, F1, F2), ops(t_n, G2, G1), -1.0)
                  + orientation_residual(s_nm, ops(t_n, G1, G2), ops(t_m, F2, F1), -1.0)
                  + orientation_residual(c_m, ops(t_m, F1, F2), ops(t_m, F2, F1), -1.0)
                  + orientation_residual(c_n, ops(t_n, G1, G2), ops(t_n, G2, G1), -1.0)) / 6.0
    np.testing.assert_allclose(float(terms["orientation"]), float(ref_orient), rtol=1e-4)
    # one map on its own, both signs
    for sign in (1.0, -1.0):
        np.testing.assert_allclose(
            float(orientation_residual_from_tensors(d_mn, t_m, t_n, F1, G1, sign)),
            float(orientation_residual(d_mn, orientation_operators(t_m, F1), orientation_operators(t_n, G1), sign)),
            rtol=1e-4)

    km, kn = jax.random.split(key)
    im, in_ = _sample(km, rec_m["mask"], cfg.n_samples), _sample(kn, rec_n["mask"], cfg.n_samples)
    cat = lambda fs, idx: jnp.concatenate(fs, axis=1)[idx]  # noqa: E731
    fm, fm_sw, fn, fn_sw = cat(feats_m, im), cat(feats_m[::-1], im), cat(feats_n, in_), cat(feats_n[::-1], in_)
    pm, pn = rec_m["fm_evecs"][im], rec_n["fm_evecs"][in_]
    tau = cfg.temperature
    ref_coupling = (coupling_residual(d_mn, pm, pn, soft_point_map(fm, fn, tau))
                    + coupling_residual(d_nm, pn, pm, soft_point_map(fn, fm, tau))
                    + coupling_residual(s_mn, pm, pn, soft_point_map(fm, fn_sw, tau))
                    + coupling_residual(s_nm, pn, pm, soft_point_map(fn, fm_sw, tau))
                    + coupling_residual(c_m, pm, pm, soft_point_map(fm, fm_sw, tau))
                    + coupling_residual(c_n, pn, pn, soft_point_map(fn, fn_sw, tau))) / 6.0
    np.testing.assert_allclose(float(terms["coupling"]), float(ref_coupling), rtol=1e-4)


def test_config_refuses_unknown_terms_and_negative_weights():
    assert UnsupervisedConfig.from_items([("coupling", 0.5)]).coupling == 0.5
    with pytest.raises(DfmError, match="unknown unsupervised loss option"):
        UnsupervisedConfig.from_items([("bijectivty", 1.0)])
    with pytest.raises(DfmError, match=">= 0"):
        UnsupervisedConfig.from_items([("orientation", -1.0)])
    assert set(TERMS) <= {f.name for f in dataclasses.fields(UnsupervisedConfig)}


# ----------------------------------------------------------------------------- training, adaptation


@pytest.fixture(scope="module")
def unsup_run(unlabelled, tmp_path_factory):
    cfg = TrainConfig(model=TINY_WKS_MIRROR, data_root=unlabelled.root, steps=40, lr=3e-3, lr_end=1e-3, n_val_pairs=0,
                      loss="unsupervised", batch_pairs=2)
    wd = str(tmp_path_factory.mktemp("unsup_run"))
    params, _ = train(cfg, wd, ckpt_every=20, log_every=5, progress=False, log=lambda s: None)
    return cfg, wd, params


def test_unsupervised_training_runs_without_any_correspondence_file(unsup_run):
    cfg, wd, params = unsup_run
    with open(os.path.join(wd, "history.jsonl")) as f:
        losses = [r["loss"] for r in map(json.loads, f) if "loss" in r]
    assert all(np.isfinite(losses))
    print("unsupervised losses", [round(x, 3) for x in losses])
    assert losses[-1] < 0.8 * losses[0], losses  # the loss is optimised, not just evaluated


def test_supervised_training_on_unlabelled_shapes_is_one_clear_error(unlabelled, tmp_path):
    cfg = TrainConfig(model=TINY_WKS, data_root=unlabelled.root, steps=2, n_val_pairs=0)
    with pytest.raises(DfmError, match="ground-truth file is missing"):
        train(cfg, str(tmp_path / "sup"), progress=False, log=lambda s: None)


def test_adaptation_changes_weights_deterministically_and_keeps_the_matcher(unlabelled, unsup_run):
    cfg, wd, params = unsup_run
    meshes = [unlabelled.mesh(n) for n in unlabelled.split("test")]
    acfg = AdaptConfig(steps=3, lr=1e-3)
    bank = bank_from_meshes(meshes, cfg.model, orient_fn=orientation_tensor)
    a1, losses = adapt(cfg.model, params, bank, acfg, progress=False)
    a2, _ = adapt(cfg.model, params, bank, acfg, progress=False)
    from dfmjax.adapt import _adapt_step, adapt_train_config
    from dfmjax.checkpoint import load_params

    # from a checkpoint (parameters restored onto the device, a fresh optimiser state):
    # three adaptations, one compilation of the step (step 2 once compiled it again)
    adapt(cfg.model, load_params(wd)[1], bank, acfg, progress=False)
    assert _adapt_step(adapt_train_config(cfg.model, acfg))[1]._cache_size() == 1
    assert losses.shape == (3,) and np.all(np.isfinite(losses))
    leaves = lambda t: [np.asarray(x) for x in jax.tree_util.tree_leaves(t)]  # noqa: E731
    for x, y in zip(leaves(a1), leaves(a2)):
        np.testing.assert_array_equal(x, y)
    assert any(np.abs(x - y).max() > 0 for x, y in zip(leaves(a1), leaves(params)))
    # through the matcher: same result as adapt_meshes, and the matcher's own weights stay
    matcher = Matcher(cfg.model, params, k_refine=0)
    r = matcher.match(meshes[0], meshes[1], refine=False, adapt=acfg)
    for x, y in zip(leaves(matcher.params), leaves(params)):
        np.testing.assert_array_equal(x, y)
    via = Matcher(cfg.model, adapt_meshes(cfg.model, params, meshes, acfg), k_refine=0)
    r2 = via.match(meshes[0], meshes[1], refine=False)
    np.testing.assert_array_equal(r.raw["direct_ab"], r2.raw["direct_ab"])
    with pytest.raises(DfmError, match="at least two shapes"):
        adapt(cfg.model, params, bank_from_meshes(meshes[:1], cfg.model, orient_fn=orientation_tensor), acfg,
              progress=False)
    with pytest.raises(DfmError, match="orientation tensors"):
        adapt(cfg.model, params, build_bank(unlabelled, unlabelled.split("test"), cfg.model, with_gt=False,
                                            progress=False), acfg, progress=False)


def _run(args, cwd=REPO):
    env = dict(os.environ, PYTHONPATH=REPO)
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600)


def test_adapt_script_writes_a_loadable_checkpoint_without_ground_truth(unlabelled, unsup_run, tmp_path):
    _, wd, _ = unsup_run
    out = str(tmp_path / "adapted")
    pairs = tmp_path / "pairs.txt"
    a, b = unlabelled.split("test")[:2]
    pairs.write_text(f"{a} {b}\n")
    p = _run(["experiments/adapt.py", "--checkpoint", wd, "--data_root", unlabelled.root, "--pairs", str(pairs),
              "--out", out, "--steps", "3", "--lr", "1e-3", "--noprogress"])  # the settings of the test above:
    # the same compiled step, so the run's shared XLA cache serves it
    assert p.returncode == 0, p.stderr[-2000:]
    info = json.load(open(os.path.join(out, "adapt.json")))
    assert info["used_ground_truth"] is False and info["shapes"] == sorted([a, b]) and len(info["losses"]) == 3
    Matcher.from_checkpoint(out, k_refine=0)  # loads like any checkpoint
    # bad flags: one line, exit 2, nothing written
    bad = str(tmp_path / "bad")
    p = _run(["experiments/adapt.py", "--checkpoint", wd, "--data_root", unlabelled.root, "--out", bad,
              "--steps", "0"])
    assert p.returncode == 2 and "Traceback" not in p.stderr and "--steps" in p.stderr, p.stderr
    assert not os.path.exists(bad)
    p = _run(["experiments/adapt.py", "--checkpoint", wd, "--data_root", unlabelled.root, "--out", out])
    assert p.returncode == 2 and "already holds a checkpoint" in p.stderr, p.stderr
