"""Parts of training not covered end to end elsewhere: the ground truth of all six maps, the
validation function, and a short KPConv run through ``train`` and ``Matcher``."""

import os
import shutil

import jax
import numpy as np
import pytest

from dfmjax import synthetic
from dfmjax.batching import build_bank
from dfmjax.datasets import ShapeDataset
from dfmjax.errors import DfmError
from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig, gt_six_maps, train

K = 12


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("family"))
    synthetic.write_family(root, n_train=4, n_test=2, seed=3, n_subdiv=1)
    return ShapeDataset(root)


@pytest.fixture(scope="module")
def masked(family, tmp_path_factory):
    """The family with a few landmark lines marked as placeholders (as a cut perturbation does)."""
    root = str(tmp_path_factory.mktemp("masked") / "fam")
    shutil.copytree(family.root, root)
    corres = os.path.join(root, "shapes", "corres")
    rng = np.random.default_rng(0)
    for i, name in enumerate(family.names[:3]):
        n = len(family.landmarks(name))
        for suffix in (".mask", ".sym.mask"):
            keep = rng.random(n) > (0.2 if i == 0 else 0.05)
            with open(os.path.join(corres, name + suffix), "w") as f:
                f.write("".join(f"{int(k)}\n" for k in keep))
    return ShapeDataset(root)


def _rows(ds, name, sym):
    """``Phi[x.vts]`` (or ``x.sym.vts``) on the first K eigenvectors, zero on masked lines."""
    idx = ds.sym_landmarks(name) if sym else ds.landmarks(name)
    rows = ds.basis(name, K).evecs[idx, :K]
    return np.where(ds.landmark_mask(name, sym=sym)[:, None], rows, 0.0).astype(np.float32)


@pytest.mark.parametrize("which", ["clean", "masked"])
def test_gt_six_maps_equal_the_datasets_ground_truth_maps(family, masked, which):
    """All six maps of the training ground truth against ShapeDataset.gt_fmap (numpy least squares
    on the landmark pairs of each map's kind, masked lines dropped): the same maps."""
    ds = family if which == "clean" else masked
    M, N = ds.names[0], ds.names[1]
    gt = gt_six_maps(*(jax.numpy.asarray(_rows(ds, n, s)) for n, s in ((M, False), (M, True), (N, False), (N, True))))
    expect = {
        "direct_mn": ds.gt_fmap(M, N, "direct", K),
        "direct_nm": ds.gt_fmap(N, M, "direct", K),
        "symmetric_mn": ds.gt_fmap(M, N, "symmetric", K),
        "symmetric_nm": ds.gt_fmap(N, M, "symmetric", K),
        "self_m": ds.gt_fmap(M, M, "self_symmetry", K),
        "self_n": ds.gt_fmap(N, N, "self_symmetry", K),
    }
    for field, C in expect.items():
        got = np.asarray(getattr(gt, field))
        assert got.shape == (K, K)
        np.testing.assert_allclose(got, C, atol=2e-3 * np.abs(C).max(), err_msg=field)
    # the maps differ from each other: the kinds are not mixed up
    assert np.abs(expect["direct_mn"] - expect["symmetric_mn"]).max() > 0.1
    if which == "masked":
        assert not ds.landmark_mask(M).all()


@pytest.mark.parametrize("which", ["clean", "masked"])
def test_gt_six_maps_of_the_bank_rows(family, masked, which):
    """The training bank's ground-truth rows (masked lines included) give gt_six_maps the same maps
    as the dataset's ground truth: what training actually fits."""
    ds = family if which == "clean" else masked
    cfg = ModelConfig("diffusionnet", (("preset", "cpu"), ("width", 8), ("n_blocks", 1), ("k_eig", 16)), k=K)
    names = ds.names[:2]
    bank = build_bank(ds, names, cfg, progress=False)
    gt = gt_six_maps(bank.lm_evecs[0], bank.sym_evecs[0], bank.lm_evecs[1], bank.sym_evecs[1])
    for field, (a, b, kind) in (("direct_mn", (0, 1, "direct")), ("symmetric_nm", (1, 0, "symmetric")),
                                ("self_m", (0, 0, "self_symmetry"))):
        C = ds.gt_fmap(names[a], names[b], kind, K)
        np.testing.assert_allclose(np.asarray(getattr(gt, field)), C, atol=2e-3 * np.abs(C).max(), err_msg=field)


# --------------------------------------------------------------------------- validation


TINY_DN = ModelConfig("diffusionnet", (("preset", "cpu"), ("width", 8), ("n_blocks", 1), ("out_dim", 8),
                                      ("k_eig", 16)), k=K)


def test_make_validation_fn_scores_fixed_training_pairs(family, monkeypatch):
    from dfmjax import evaluation
    from dfmjax.model import init_params

    cfg = TrainConfig(model=TINY_DN, data_root=family.root, steps=1, n_val_pairs=3, seed=5)
    seen = []
    real = evaluation.evaluate

    def spy(matcher, dataset, pairs, **kw):
        seen.append((list(pairs), matcher.params, kw.get("refine")))
        return real(matcher, dataset, pairs, **kw)

    monkeypatch.setattr(evaluation, "evaluate", spy)
    fn = evaluation.make_validation_fn(cfg, family)
    bank = build_bank(family, family.names[:1], cfg.model, with_gt=False, progress=False)
    rec = {k: v[0] for k, v in bank.records.items()}
    p1 = init_params(jax.random.PRNGKey(1), cfg.model, rec)
    p2 = init_params(jax.random.PRNGKey(2), cfg.model, rec)
    r1, r2 = fn(p1, 10), fn(p2, 20)
    for r in (r1, r2):
        assert set(r) == {"direct", "symmetric", "self_symmetry"} and all(np.isfinite(v) for v in r.values())
    (pairs1, params1, refine1), (pairs2, params2, _) = seen
    assert pairs1 == pairs2 and len(pairs1) == 3  # the same pairs at every validation
    train_split = set(family.split("train"))
    assert all(a in train_split and b in train_split and a != b for a, b in pairs1)  # never the test split
    assert params1 is p1 and params2 is p2 and refine1 is False  # the parameters it is handed, raw maps
    assert r1 != r2
    # another training seed scores the same pairs (runs that differ in seed stay comparable)
    import dataclasses

    evaluation.make_validation_fn(dataclasses.replace(cfg, seed=0), family)(p1, 30)
    assert seen[-1][0] == pairs1
    with pytest.raises(DfmError, match="test split"):
        evaluation.make_validation_fn(TrainConfig(model=TINY_DN, data_root=family.root, n_val_pairs=2,
                                                  **({"val_split": "test"} if "val_split" in
                                                     TrainConfig.__dataclass_fields__ else {"split": "test"})),
                                      family)


# --------------------------------------------------------------------------- KPConv end to end


TINY_KP = ModelConfig("kpconv", (("first_subsampling_dl", 0.08), ("num_levels", 3), ("first_features", 8),
                                 ("out_dim", 6), ("num_kernel_points", 15)), k=K)


def test_kpconv_trains_checkpoints_and_matches(family, tmp_path):
    """A few KPConv steps through ``train`` (loss finite, weights move, checkpoint written), then the
    checkpoint through ``Matcher``: all six maps, point maps of the right lengths and range."""
    from dfmjax.inference import Matcher
    from dfmjax.train import load_params

    cfg = TrainConfig(model=TINY_KP, data_root=family.root, steps=4, batch_pairs=2, lr=1e-2, n_val_pairs=0)
    bank = build_bank(family, family.split("train"), cfg.model, progress=False)
    wd = str(tmp_path / "kp")
    logs = []
    params, summary = train(cfg, wd, ckpt_every=2, log_every=1, bank=bank, progress=False, log=logs.append)
    import json
    import os

    with open(os.path.join(wd, "history.jsonl")) as f:
        losses = [r["loss"] for r in map(json.loads, f) if "loss" in r]
    assert len(losses) == 4 and all(np.isfinite(losses)), losses
    assert summary["last_step"] == 4 and np.isfinite(summary["last_loss"])
    cfg2, loaded, step = load_params(wd)
    assert step == 4 and cfg2.model.backbone == "kpconv"
    for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(loaded)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    matcher = Matcher.from_checkpoint(wd, k_refine=16)
    a, b = family.split("test")
    ma, mb = family.mesh(a), family.mesh(b)
    r = matcher.match(ma, mb)
    for name, n_src, n_tgt in (("direct_ab", ma, mb), ("symmetric_ab", ma, mb), ("self_a", ma, ma)):
        for maps in (r.raw, r.refined):
            p = np.asarray(maps[name])
            assert p.shape == (n_src.n_vertices,) and p.min() >= 0 and p.max() < n_tgt.n_vertices
    for field in ("direct_mn", "direct_nm", "symmetric_mn", "symmetric_nm", "self_m", "self_n"):
        C = np.asarray(getattr(r.fmaps, field))
        assert C.shape == (K, K) and np.isfinite(C).all()
    # feature-guided refinement: KPConv's features live on sub-sampled points, so every vertex takes
    # those of its nearest point (this used to fail on a shape mismatch)
    from dfmjax.model import shape_features
    from dfmjax.refine import RefineConfig

    guided = Matcher.from_checkpoint(wd, refinement=RefineConfig(k_end=16, step=4, feature_weight=0.5,
                                                                             pair_consensus=("symmetric",)))
    pa = guided.prepare(ma)
    f1, f2 = shape_features(guided.params, guided.model, jax.tree_util.tree_map(np.asarray, pa.record))
    points = np.concatenate([np.asarray(f1), np.asarray(f2)], axis=1)
    assert points.shape[0] < ma.n_vertices  # the features are not per vertex
    feats = np.asarray(guided.vertex_features(pa))
    assert feats.shape == (len(pa.mask), points.shape[1])
    np.testing.assert_allclose(feats[: ma.n_vertices], points[pa.vertex_to_point[: ma.n_vertices]],
                               rtol=1e-3, atol=1e-4)  # jit against eager rounding
    assert not feats[ma.n_vertices:].any()
    # ... and, jitted with it, the pair consensus of the symmetric map: the medoid of ZoomOut's
    # symmetric map (from the same matcher without it) and its routes through the direct and self maps
    from dfmjax.consensus import medoid_map

    which = ("direct_ab", "symmetric_ab", "self_a", "self_b")
    rg = guided.match(ma, mb, which=which)
    plain = Matcher.from_checkpoint(wd, refinement=RefineConfig(k_end=16, step=4, feature_weight=0.5))
    rp = plain.match(ma, mb, which=which)
    d, s_ab, sa, sb = (np.asarray(rg.refined[w]) for w in which)
    assert d.shape == s_ab.shape == (ma.n_vertices,) and min(d.min(), s_ab.min()) >= 0
    assert max(d.max(), s_ab.max()) < mb.n_vertices
    for w in ("direct_ab", "self_a", "self_b"):
        np.testing.assert_array_equal(np.asarray(rp.refined[w]), np.asarray(rg.refined[w]))
    xyz_b = plain.prepare(mb).xyz[: mb.n_vertices]
    expect = medoid_map(np.stack([np.asarray(rp.refined["symmetric_ab"]), sb[d], d[sa]]), xyz_b)
    assert np.mean(expect == s_ab) > 0.99  # jit against eager rounding of near-ties


def test_class_grouped_pairs_stay_within_a_class_and_cover_it():
    """pair_groups='class' (multi-species collections such as TOSCA): every drawn pair joins two
    distinct shapes of one class, a shape alone in its class is never drawn, every ordered
    pair of a class is reached; the default draw is unchanged, and a split without any
    class of two is refused by name."""
    from dfmjax.train import pair_groups, sample_pairs

    names = ["cat0", "cat1", "cat10", "dog0", "dog1", "wolf0", "horse0", "horse5", "horse6"]
    groups = pair_groups(names, "class")
    stem = [n.rstrip("0123456789") for n in names]
    seen = set()
    for step in range(400):
        for a, b in sample_pairs(len(names), 4, 0, step, groups):
            assert a != b and stem[a] == stem[b] and names[a] != "wolf0", (names[a], names[b])
            seen.add((int(a), int(b)))
    expected = {(a, b) for a in range(9) for b in range(9) if a != b and stem[a] == stem[b]}
    assert seen == expected
    assert pair_groups(names, "") is None
    np.testing.assert_array_equal(sample_pairs(9, 4, 0, 7), sample_pairs(9, 4, 0, 7, None))
    with pytest.raises(DfmError, match="no class"):
        pair_groups(["cat0", "dog0"], "class")
    with pytest.raises(DfmError, match="pair_groups"):
        TrainConfig(pair_groups="species")
    from dfmjax.adapt import AdaptConfig, adapt_train_config  # test-time adaptation draws its pairs the same way

    assert adapt_train_config(ModelConfig(), AdaptConfig(pair_groups="class")).pair_groups == "class"
    with pytest.raises(DfmError, match="pair_groups"):
        adapt_train_config(ModelConfig(), AdaptConfig(pair_groups="species"))


def test_best_validated_step_reads_the_history(tmp_path):
    """The lowest validation figure among the given steps: the label-free loss when the
    validation had no labels, else the direct error; a cut last line is skipped."""
    import json

    from dfmjax.train import best_validated_step

    wd = tmp_path / "run"
    wd.mkdir()
    assert best_validated_step(str(wd)) is None  # no history yet
    lines = [{"step": 10, "loss": 1.0}, {"step": 250, "val": {"label_free_loss": 1.03}},
             {"step": 500, "val": {"label_free_loss": 0.80}}, {"step": 750, "val": {"label_free_loss": 0.85}}]
    (wd / "history.jsonl").write_text("".join(json.dumps(x) + "\n" for x in lines) + '{"step": 1000, "val": {"lab')
    assert best_validated_step(str(wd)) == {"step": 500, "metric": "label_free_loss", "value": 0.80}
    assert best_validated_step(str(wd), [250, 750])["step"] == 750  # step 500's checkpoint is gone
    assert best_validated_step(str(wd), [1000]) is None
    (wd / "history.jsonl").write_text(json.dumps({"step": 5, "val": {"direct": 3.2, "symmetric": 1.0}}) + "\n"
                                      + json.dumps({"step": 9, "val": {"direct": 3.1, "symmetric": 9.0}}) + "\n")
    assert best_validated_step(str(wd)) == {"step": 9, "metric": "direct", "value": 3.1}


def test_a_resume_cuts_the_history_back_to_its_checkpoint(tmp_path):
    """``_cut_history``: the records after the checkpoint's step and a line cut by a kill go; a
    history with nothing to drop is left as it is (not rewritten)."""
    import json

    from dfmjax.cache import read_json_lines
    from dfmjax.train import _cut_history

    path = tmp_path / "history.jsonl"
    recs = [{"step": s, "loss": 1.0 / s} for s in (1, 2, 3)]
    path.write_text("".join(json.dumps(r) + "\n" for r in recs) + '{"step": 4, "lo')
    assert [r["step"] for r in read_json_lines(str(path))] == [1, 2, 3]  # the cut line is skipped
    _cut_history(str(path), 2)
    assert read_json_lines(str(path)) == recs[:2] and path.read_text().count("\n") == 2
    before = os.stat(path).st_mtime_ns
    _cut_history(str(path), 5)
    assert os.stat(path).st_mtime_ns == before and read_json_lines(str(tmp_path / "none.jsonl")) == []
