"""The point loss (dfmjax.point_loss): its cross-entropy, its feature pairings, its config checks,
and that a supervised step adds exactly it to the spectral loss."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dfmjax import synthetic
from dfmjax.batching import build_bank
from dfmjax.datasets import ShapeDataset
from dfmjax.errors import DfmError
from dfmjax.model import ModelConfig, init_params
from dfmjax.point_loss import channel_normalise, landmark_nce, pair_point_loss
from dfmjax.train import TrainConfig, batch_for_step, gt_six_maps, make_loss_fn, step_pairs

TAU = 0.05


def _reference_nce(src, tgt, mask, i_src, i_tgt, valid, tau):
    c = src.shape[1]
    out = []
    for q, t, v in zip(i_src, i_tgt, valid):
        if not v:
            continue
        logits = -((tgt - src[q]) ** 2).sum(1) / (tau * c)
        logits = logits[mask > 0]
        pos = -((tgt[t] - src[q]) ** 2).sum() / (tau * c)
        m = logits.max()
        out.append(m + np.log(np.exp(logits - m).sum()) - pos)
    return float(np.mean(out))


def test_landmark_nce_is_the_cross_entropy_of_the_true_row():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(40, 6)).astype(np.float32)
    tgt = (src + 0.05 * rng.normal(size=src.shape)).astype(np.float32)
    mask = np.ones(40, np.float32)
    mask[-3:] = 0  # padding: never a candidate
    i_src = rng.integers(0, 37, 12).astype(np.int32)
    valid = np.ones(12, bool)
    valid[2] = False
    right = landmark_nce(src, tgt, mask, i_src, i_src, valid, 1.0)
    np.testing.assert_allclose(float(right), _reference_nce(src, tgt, mask, i_src, i_src, valid, 1.0), rtol=1e-4)
    wrong = np.roll(i_src, 1)
    assert float(landmark_nce(src, tgt, mask, i_src, wrong, valid, TAU)) > 10 * float(
        landmark_nce(src, tgt, mask, i_src, i_src, valid, TAU))
    # a padded row identical to a query changes nothing; an invalid query's label counts for nothing
    tgt2 = tgt.copy()
    tgt2[-1] = src[i_src[0]]
    labels = i_src.copy()
    labels[2] = 0
    np.testing.assert_allclose(float(landmark_nce(src, tgt2, mask, i_src, labels, valid, TAU)),
                               float(landmark_nce(src, tgt, mask, i_src, i_src, valid, TAU)), rtol=1e-5)
    assert float(landmark_nce(src, tgt, mask, i_src, i_src, np.zeros(12, bool), TAU)) == 0.0


def test_channel_normalise_gives_unit_mean_square_on_real_rows():
    rng = np.random.default_rng(1)
    f = rng.normal(size=(30, 5)) * np.array([0.1, 1, 10, 100, 3])
    mask = (np.arange(30) < 25).astype(np.float32)
    g = np.asarray(channel_normalise(jnp.asarray(f, jnp.float32), jnp.asarray(mask)))
    np.testing.assert_allclose((g[:25] ** 2).mean(0), np.ones(5), rtol=1e-4)
    assert np.all(g[25:] == 0)


def test_pair_point_loss_pairs_the_features_as_the_six_maps_do():
    """Features built so that [F1, F2] at t equals [G1, G2] at vts_n[t] and [G2, G1] / [F2, F1] at
    the mirrored landmark (an involution p): all three terms find their true vertex; labels that
    ignore the mirror (sym = vts) make the symmetric and self terms large."""
    rng = np.random.default_rng(2)
    P, D = 60, 8
    p = np.arange(P).reshape(-1, 2)[:, ::-1].reshape(-1)  # an involution without fixed points
    A = rng.normal(size=(P, D)).astype(np.float32)
    B = A[p]
    feats = (jnp.asarray(A), jnp.asarray(B))
    mask = jnp.ones(P)
    vts = np.arange(P, dtype=np.int32)
    good = (vts, p.astype(np.int32), vts, p.astype(np.int32))
    key = jax.random.PRNGKey(0)
    low = float(pair_point_loss(feats, feats, mask, mask, good, key, 64, TAU))
    high = float(pair_point_loss(feats, feats, mask, mask, (vts, vts, vts, vts), key, 64, TAU))
    assert low < 0.05 and high > 1.0
    # placeholder landmarks (-1) are left out: marking every wrong label as one gives the low loss
    masked = (vts, np.full(P, -1, np.int32), vts, np.full(P, -1, np.int32))
    assert float(pair_point_loss(feats, feats, mask, mask, masked, key, 64, TAU)) < 0.05


def test_config_refuses_the_point_loss_where_it_cannot_apply():
    kp = ModelConfig(backbone="kpconv", backbone_cfg=(("preset", "cpu"),))
    with pytest.raises(DfmError, match="point_weight"):
        TrainConfig(model=kp, point_weight=1.0)
    with pytest.raises(DfmError, match="point_weight"):
        TrainConfig(loss="unsupervised", point_weight=1.0)
    with pytest.raises(DfmError, match="point_weight"):
        TrainConfig(point_weight=-1.0)
    with pytest.raises(DfmError, match="point_samples"):
        TrainConfig(point_weight=1.0, point_samples=0)
    with pytest.raises(DfmError, match="point_temperature"):
        TrainConfig(point_weight=1.0, point_temperature=0.0)
    cfg = TrainConfig(point_weight=0.5)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    old = cfg.to_dict()
    for k in ("point_weight", "point_samples", "point_temperature"):
        del old[k]  # a config.json written before the point loss existed
    assert TrainConfig.from_dict(old).point_weight == 0.0


def test_a_supervised_step_adds_the_point_loss_to_the_spectral_loss(tmp_path):
    synthetic.write_family(str(tmp_path), n_train=3, n_test=1, seed=4, n_subdiv=1)
    ds = ShapeDataset(str(tmp_path))
    model = ModelConfig("diffusionnet", (("preset", "cpu"), ("width", 8), ("n_blocks", 1), ("out_dim", 8),
                                         ("k_eig", 16)), k=12)
    cfg0 = TrainConfig(model=model, data_root=ds.root, batch_pairs=2, steps=1, augment=False)
    cfg = dataclasses.replace(cfg0, point_weight=2.0, point_samples=32)
    bank = build_bank(ds, ds.names[:3], model, progress=False)
    assert bank.lm_index.shape == bank.lm_evecs.shape[:2] and bank.lm_index.max() < bank.records["mask"].shape[1]
    params = init_params(jax.random.PRNGKey(0), model, {k: v[0] for k, v in bank.records.items()})
    rec_m, rec_n, lm0 = batch_for_step(bank, cfg0, 0)
    _, _, lm = batch_for_step(bank, cfg, 0)
    assert len(lm0) == 4 and len(lm) == 8
    idx = step_pairs(3, cfg, 0)
    np.testing.assert_array_equal(lm[4], bank.lm_index[idx[:, 0]])
    np.testing.assert_array_equal(lm[7], bank.sym_index[idx[:, 1]])
    key = jax.random.PRNGKey(7)
    gt = jax.vmap(gt_six_maps)(*lm0)
    spectral = make_loss_fn(cfg0)(params, rec_m, rec_n, gt, key)
    total = make_loss_fn(cfg)(params, rec_m, rec_n, (gt, lm[4:]), key)
    # the point term by hand, with the keys the step draws (one per pair after the augmentation's)
    from dfmjax.model import shape_features

    keys = jax.random.split(jax.random.split(key)[1], 2)
    point = []
    for b in range(2):
        rm = {k: v[b] for k, v in rec_m.items()}
        rn = {k: v[b] for k, v in rec_n.items()}
        point.append(pair_point_loss(shape_features(params, model, rm), shape_features(params, model, rn),
                                     rm["mask"], rn["mask"], tuple(x[b] for x in lm[4:]), keys[b], 32, cfg.point_temperature))
    assert float(np.mean(point)) > 0.5  # an untrained network does not find the true vertices
    np.testing.assert_allclose(float(total), float(spectral) + 2.0 * float(np.mean(point)), rtol=1e-4)
