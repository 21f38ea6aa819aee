"""End-to-end: train on the generated family, resume exactly, match, self-symmetry."""

import dataclasses
import os

import jax
import numpy as np
import pytest

from dfmjax import synthetic
from dfmjax.batching import build_bank
from dfmjax.checkpoint import committed_steps
from dfmjax.datasets import ShapeDataset
from dfmjax.errors import DfmError
from dfmjax.evaluation import evaluate
from dfmjax.inference import Matcher
from dfmjax.model import ModelConfig, init_params
from dfmjax.train import TrainConfig, load_params, train

TINY = ModelConfig(
    backbone="diffusionnet",
    backbone_cfg=(("preset", "cpu"), ("width", 24), ("n_blocks", 2), ("out_dim", 32), ("k_eig", 48)),
    k=20,
)


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("family"))
    synthetic.write_family(root, n_train=6, n_test=3, seed=1, n_subdiv=1)
    return ShapeDataset(root)


@pytest.fixture(scope="module")
def cfg(family):
    return TrainConfig(model=TINY, data_root=family.root, steps=120, lr=3e-3, lr_end=3e-4, n_val_pairs=0)


@pytest.fixture(scope="module")
def bank(family, cfg):
    return build_bank(family, family.split("train"), cfg.model, progress=False)


@pytest.fixture(scope="module")
def trained(tmp_path_factory, cfg, bank):
    wd = str(tmp_path_factory.mktemp("run"))
    params, hist = train(cfg, wd, ckpt_every=60, log_every=20, bank=bank, progress=False, log=lambda s: None)
    return wd, params


def _losses(wd):
    import json

    with open(os.path.join(wd, "history.jsonl")) as f:
        return [r["loss"] for r in map(json.loads, f) if "loss" in r]


def _gt_fmap_error(ds, pairs, k, kind):
    """Mean error of the point maps read off the ground-truth k x k functional maps (numpy/KD-tree,
    independent of the library's point-map code)."""
    from scipy.spatial import cKDTree

    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.metrics import map_error

    errs = []
    for a, b in pairs:
        C_ba = ds.gt_fmap(b, a, kind, k)
        emb_b = ds.basis(b, k).evecs[:, :k] @ C_ba.T
        p2p_ab = cKDTree(emb_b).query(ds.basis(a, k).evecs[:, :k])[1]
        errs.append(map_error(p2p_ab, ds.ground_truth(a, b, kind), GeodesicDistances(ds.mesh(b))))
    return float(np.mean(errs))


def test_training_lowers_loss_and_errors(family, cfg, bank, trained):
    wd, params = trained
    losses = _losses(wd)
    assert losses[-1] < 0.6 * losses[0], losses
    pairs = family.pairs("test")
    untrained = init_params(jax.random.PRNGKey(123), cfg.model, {k: v[0] for k, v in bank.records.items()})
    r0 = evaluate(Matcher(cfg.model, untrained, k_refine=0), family, pairs, refine=False, progress=False)["raw"]
    r1 = evaluate(Matcher(cfg.model, params, k_refine=0), family, pairs, refine=False, progress=False)["raw"]
    print("untrained", {k: round(r0[k], 2) for k in ("direct", "symmetric", "self_symmetry")})
    print("trained  ", {k: round(r1[k], 2) for k in ("direct", "symmetric", "self_symmetry")})
    # XYZ-input random features already align the (upright) generated shapes fairly well
    # directly, so the untrained direct map is no failure to beat by a fixed ratio. What the
    # method must do is pull every map towards its ground truth (the loss is ||C - C_gt||²):
    # the direct map must close a clear part of the gap between the untrained map and the
    # k-dimensional ground-truth map's own point map (the best a k = 20 map can be read as),
    # and the left-right maps, which an untrained (or single-Siamese) network cannot do at
    # all, must come down to a few times that level.
    # (seen, generator v2: direct 5.01 -> 4.46 with the ground truth's map at 2.71, i.e. 24%
    # of the gap closed; symmetric 62.3 -> 5.8, self-symmetry 59.0 -> 4.5, after 120 steps)
    floor = _gt_fmap_error(family, pairs, cfg.model.k, "direct")
    closed = (r0["direct"] - r1["direct"]) / (r0["direct"] - floor)
    print(f"direct: ground-truth k={cfg.model.k} map {floor:.2f}; gap closed {closed:.0%}")
    assert closed > 0.15, (r0["direct"], r1["direct"], floor)
    for kind in ("symmetric", "self_symmetry"):
        assert r1[kind] < 0.3 * r0[kind], (kind, r0[kind], r1[kind])


def test_kill_and_resume_is_exact(tmp_path, cfg, bank, monkeypatch):
    import dfmjax.train as train_mod

    made = []  # every run's jitted step, to count its compilations

    def spy(*a, **k):
        made.append(make(*a, **k))
        return made[-1]

    make = train_mod.make_bank_step
    monkeypatch.setattr(train_mod, "make_bank_step", spy)
    short = dataclasses.replace(cfg, steps=4)
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    full, _ = train(short, a, ckpt_every=2, bank=bank, progress=False, log=lambda s: None, keep_checkpoints=1)
    train(short, b, ckpt_every=2, stop_at=2, bank=bank, progress=False, log=lambda s: None)  # "killed" after 2
    resumed, _ = train(short, b, ckpt_every=2, bank=bank, progress=False, log=lambda s: None)
    for x, y in zip(jax.tree_util.tree_leaves(full), jax.tree_util.tree_leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # keep_checkpoints: the latest step alone in a, the default's latest two in b
    assert committed_steps(os.path.join(a, "checkpoints")) == [4]
    assert committed_steps(os.path.join(b, "checkpoints")) == [2, 4]
    # no run compiled its step twice, fresh or resumed (a compilation of the step costs 15-20 s
    # on a 5k-vertex pair; test_unsupervised checks adaptation from a checkpoint, where it happened)
    assert [f._cache_size() for f in made] == [1, 1, 1]
    # a different config in the same workdir is refused
    with pytest.raises(DfmError, match="different config"):
        train(dataclasses.replace(short, lr=1e-2), b, bank=bank, progress=False, log=lambda s: None)


def test_pair_forms_give_the_same_loss_and_gradient(cfg, bank):
    """One device accumulates each pair's gradient in a scan; a mesh vmaps the pairs; the
    loss of lax.map differentiated as a whole is the reference: the same loss and gradient."""
    import jax.numpy as jnp

    from dfmjax.train_step import _loss_and_grads_fn, gt_six_maps, make_loss_fn

    rec = lambda rows: jax.tree_util.tree_map(lambda a: jnp.asarray(a[rows]), dict(bank.records))  # noqa: E731
    rows_m, rows_n = np.array([0, 1, 2]), np.array([3, 0, 1])
    gt = jax.vmap(gt_six_maps)(*(jnp.asarray(x) for x in (bank.lm_evecs[rows_m], bank.sym_evecs[rows_m],
                                                           bank.lm_evecs[rows_n], bank.sym_evecs[rows_n])))
    params = init_params(jax.random.PRNGKey(0), cfg.model, {k: v[0] for k, v in bank.records.items()})
    key = jax.random.PRNGKey(1)
    args = (params, rec(rows_m), rec(rows_n), gt, key)
    loss_acc, g_acc = jax.jit(_loss_and_grads_fn(cfg, "accumulate"))(*args)
    loss_scan, g_scan = jax.jit(_loss_and_grads_fn(cfg, "scan"))(*args)
    loss_vmap = jax.jit(make_loss_fn(cfg, pair_map="vmap"))(*args)
    np.testing.assert_allclose([float(loss_acc), float(loss_vmap)], [float(loss_scan)] * 2, rtol=1e-4)
    for a, b in zip(jax.tree_util.tree_leaves(g_acc), jax.tree_util.tree_leaves(g_scan)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-3, atol=1e-5 * float(np.abs(b).max()))
    assert float(sum(jnp.abs(x).sum() for x in jax.tree_util.tree_leaves(g_acc))) > 0
    with pytest.raises(ValueError, match="pair_map"):
        make_loss_fn(cfg, pair_map="loop")


def test_siamese_branches_separate_weights_same_code(bank, cfg):
    p = init_params(jax.random.PRNGKey(0), cfg.model, {k: v[0] for k, v in bank.records.items()})
    s1 = jax.tree_util.tree_structure(p["feat1"])
    assert s1 == jax.tree_util.tree_structure(p["feat2"])
    pairs = list(zip(jax.tree_util.tree_leaves(p["feat1"]), jax.tree_util.tree_leaves(p["feat2"])))
    # every randomly initialised weight matrix differs (biases and diffusion times start
    # from the same constants in both branches by design)
    mats = [(np.asarray(x), np.asarray(y)) for x, y in pairs if np.ndim(x) >= 2]
    assert mats and all(np.abs(x - y).max() > 0 for x, y in mats)


def test_matcher_self_symmetry_is_not_identity(family, trained):
    wd, _ = trained
    matcher = Matcher.from_checkpoint(wd, k_refine=40)
    name = family.split("test")[0]
    raw, refined = matcher.symmetry(family.mesh(name))
    n = family.mesh(name).n_vertices
    assert raw.shape == (n,) and refined.shape == (n,)
    assert np.mean(refined == np.arange(n)) < 0.2  # a single-Siamese network would give the identity
    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.metrics import map_error

    gt = family.ground_truth(name, name, "self_symmetry")
    geo = GeodesicDistances(family.mesh(name))
    err = map_error(refined, gt, geo)
    ident = map_error(np.arange(n), gt, geo)
    print(f"self-symmetry error {err:.2f} vs identity map {ident:.2f}")
    assert err < 0.35 * ident


def test_matcher_feature_guided_refinement(family, trained, tmp_path):
    """RefineConfig.feature_weight through Matcher: the features reach the refinement (the maps
    change), and the guided refinement improves on the raw map it starts from, as a refinement
    must. evaluate(), which computes each shape's features once and passes them in, writes the
    same maps."""
    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.metrics import map_error
    from dfmjax.refine import RefineConfig

    wd, _ = trained
    a, b = family.split("test")[:2]
    ma, mb = family.mesh(a), family.mesh(b)
    gt, geo = family.ground_truth(a, b, "direct"), GeodesicDistances(mb)
    err = {}
    for w in (0.0, 0.5):
        m = Matcher.from_checkpoint(wd, refinement=RefineConfig(k_end=40, step=5, feature_weight=w))
        r = m.match(ma, mb, which=("direct_ab", "symmetric_ab"))
        err[w] = (map_error(r.refined["direct_ab"], gt, geo), r.refined["direct_ab"])
    raw = map_error(r.raw["direct_ab"], gt, geo)
    print("raw", round(raw, 3), {w: round(e, 3) for w, (e, _) in err.items()})
    assert not np.array_equal(err[0.0][1], err[0.5][1])
    assert err[0.5][0] < raw
    evaluate(m, family, [(a, b)], geodesics="dijkstra", save_maps=str(tmp_path), progress=False, self_shapes=[])
    saved = np.loadtxt(tmp_path / f"{a}__{b}.direct.txt", dtype=np.int64)
    np.testing.assert_array_equal(saved, r.refined["direct_ab"])


def test_evaluate_scores_a_self_pair_and_the_self_symmetry_of_the_same_shape(family, trained, tmp_path):
    """A pairs list with the self-pair (a, a) (the 400-pair convention) beside a's self-symmetry:
    one match serves both, the pair row has its direct and symmetric errors and the shape row
    its self-symmetry, and a rerun from the records gives the same figures."""
    wd, params = trained
    a, b = family.split("test")[:2]
    m = Matcher.from_checkpoint(wd, k_refine=0)
    kw = dict(refine=False, geodesics="dijkstra", progress=False, records_dir=str(tmp_path / "rec"))
    res = evaluate(m, family, [(a, a), (a, b)], **kw)["raw"]
    rows = res["per_pair"]
    assert [(r["source"], r["target"]) for r in rows] == [(a, a), (a, b)]
    assert all(set(r) == {"source", "target", "direct", "symmetric"} for r in rows)
    assert rows[0]["direct"] < 0.5 * rows[1]["direct"]  # a shape against itself: its map is close to the identity
    assert [r["shape"] for r in res["per_shape"]] == [a, b]
    again = evaluate(m, family, [(a, a), (a, b)], **kw)["raw"]
    assert again["per_pair"] == rows and again["per_shape"] == res["per_shape"]


def test_evaluate_script_with_the_recommended_refinement(family, trained, tmp_path):
    """experiments/evaluate.py end to end with faust_wks_point's refinement flags (per-map guide
    weights, involutive self maps, the pair's own consensus of the symmetric maps): it writes
    every stage, and its records name the refinement, consensus included."""
    import json
    import subprocess
    import sys

    wd, _ = trained
    out = tmp_path / "e.json"
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    p = subprocess.run([sys.executable, os.path.join(repo, "experiments", "evaluate.py"), "--checkpoint", wd,
                        "--data_root", family.root, "--pairs", "test", "--max_pairs", "1", "--geodesics", "dijkstra",
                        "--k_refine", "40", "--refine_step", "5", "--feature_weight", "0.5",
                        "--self_feature_weight", "1.0", "--involutive_self", "--pair_consensus", "symmetric",
                        "--out", str(out), "--noprogress"],
                       capture_output=True, text=True, timeout=300, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    assert p.returncode == 0, p.stderr[-2000:]
    res = json.loads(out.read_text())
    assert res["n_pairs"] == 1
    for stage in ("raw", "zoomout"):
        assert all(np.isfinite(res[stage][k]) for k in ("direct", "symmetric", "self_symmetry")), res[stage]
    rc = res["refinement"]
    assert (rc["pair_consensus"], rc["self_feature_weight"], rc["involutive_self"]) == (["symmetric"], 1.0, True)
    assert (rc["k_end"], rc["step"], rc["feature_weight"]) == (40, 5, 0.5)


def test_matcher_feature_readout(family, trained, tmp_path):
    """Matcher(readout_feature_weight=w): each raw functional map read out once at k with the
    weighted features beside the spectral embedding, the target's feature halves swapped for
    the symmetric map (checked against a numpy argmin); the raw maps stay the paper's, and
    evaluate() scores and saves the read-out as its own stage."""
    from dfmjax.refine import feature_guides
    wd, _ = trained
    a, b = family.split("test")[:2]
    ma, mb = family.mesh(a), family.mesh(b)
    plain = Matcher.from_checkpoint(wd, k_refine=0)
    m = Matcher.from_checkpoint(wd, k_refine=0, readout_feature_weight=0.5)
    which = ("direct_ab", "symmetric_ab")
    r0, r = plain.match(ma, mb, which=which), m.match(ma, mb, which=which)
    assert r0.readout == {}
    for name in which:
        np.testing.assert_array_equal(r.raw[name], r0.raw[name])
    pa, pb = m.prepare(ma), m.prepare(mb)
    k = m.model.k
    g = {}
    for key, p in (("a", pa), ("b", pb)):
        g[key] = np.asarray(feature_guides(m.vertex_features(p), p.mass, p.mask, 0.5, k))[: p.n]
    for name, field in (("direct_ab", "direct_nm"), ("symmetric_ab", "symmetric_nm")):
        C = np.asarray(getattr(r.fmaps, field))  # b -> a
        g_a = g["a"] if name == "direct_ab" else np.roll(g["a"], g["a"].shape[1] // 2, axis=1)
        emb_b = np.concatenate([pb.evecs[: pb.n, :k] @ C.T, g["b"]], 1)
        emb_a = np.concatenate([pa.evecs[: pa.n, :k], g_a], 1)
        d = ((emb_a[:, None, :] - emb_b[None, :, :]) ** 2).sum(-1)
        want = d.argmin(1)
        assert np.mean(r.readout[name] == want) > 0.99, name
        assert np.mean(r.readout[name] != r.raw[name]) > 0.05, name  # the features moved the map
    res = evaluate(m, family, [(a, b)], geodesics="dijkstra", refine=False, save_maps=str(tmp_path),
                   progress=False, self_shapes=[])
    assert set(res) >= {"raw", "readout"} and "zoomout" not in res
    saved = np.loadtxt(tmp_path / "readout" / f"{a}__{b}.direct.txt", dtype=np.int64)
    np.testing.assert_array_equal(saved, r.readout["direct_ab"])
    with pytest.raises(ValueError, match="readout_feature_weight"):
        Matcher(m.model, m.params, readout_feature_weight=float("nan"))


def test_matcher_any_vertex_count(family, trained):
    wd, _ = trained
    cfg, params, step = load_params(wd)
    assert step == cfg.steps
    matcher = Matcher(cfg.model, params, k_refine=0, quantum=1024)
    a, b = family.split("test")[:2]
    r = matcher.match(family.mesh(a), family.mesh(b), refine=False)
    assert r.raw["direct_ab"].shape == (family.mesh(a).n_vertices,)
    assert r.raw["direct_ba"].shape == (family.mesh(b).n_vertices,)
    assert r.raw["direct_ab"].max() < family.mesh(b).n_vertices
    assert r.fmaps.direct_mn.shape == (cfg.model.k, cfg.model.k)


def test_checkpoint_in_a_folder_named_checkpoints(tmp_path, trained):
    """A workdir copied under .../checkpoints/<name> (like benchmarks/checkpoints/faust) still loads."""
    import shutil

    wd, params = trained
    dst = tmp_path / "checkpoints" / "faust"
    shutil.copytree(wd, dst)
    _, loaded, step = load_params(str(dst))
    for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(loaded)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    _, _, step2 = load_params(str(dst / "checkpoints" / str(step)))
    assert step2 == step
