"""The training step: the loss over a batch of pairs, its gradient, the guarded Adam update.

The loss of a batch is the mean over its pairs of one pair's loss: the spectral loss of
its six maps against the ground truth (:func:`gt_six_maps`), or the weighted terms of
:mod:`dfmjax.unsupervised`. The step (:func:`bank_step_fn`, compiled by
:func:`make_bank_step`) gathers its pairs' records from the device-resident bank
(:func:`dfmjax.train.device_bank`) and refuses a non-finite update inside the step.

Pairs: on one device the step takes them one after the other and accumulates their
gradients (``pair_map="accumulate"``): a :func:`jax.lax.scan` whose body is ONE pair's loss and
gradient, each with plain matrix products, summed in the carry. The batch's loss is the
mean of its pairs' losses, so this is the same gradient as differentiating the mapped loss
(``"scan"``), without what that costs on XLA's CPU backend: the backward pass of a
``lax.map`` stores every pair's activations with dynamic-update-slices and copies, 28% of
the op time in a trace of the faust_cpu step (4 pairs). :func:`jax.vmap` (``"vmap"``) makes
the network's products batched ones, slower than accumulating on CPU; a step sharded over a
device mesh uses it, since the partitioner splits the vmapped pairs over the devices
(``benchmarks/bench_pair_map.py``, ``benchmarks/results/pair_map.json``).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp
import optax

from dfmjax import distributed as dist
from dfmjax.errors import DfmError
from dfmjax.fmaps import SixMaps
from dfmjax.losses import spectral_loss
from dfmjax.model import pair_fmaps, pair_fmaps_from_features, shape_features
from dfmjax.train_config import TrainConfig
from dfmjax.unsupervised import UnsupervisedConfig, pair_terms, weighted_total

__all__ = ["PAIR_MAPS", "gt_six_maps", "gather_gt", "map_pairs", "make_loss_fn", "train_step_fn", "make_train_step",
           "bank_step_fn", "make_bank_step"]


def _lstsq_fmap(A_tgt: jax.Array, A_src: jax.Array) -> jax.Array:
    """``pinv(A_tgt) @ A_src`` for ``(L, k)`` landmark eigenvector matrices (normal equations).

    A row that is zero on either side (a masked landmark, :func:`dfmjax.batching.build_bank`)
    is left out on both sides: a real eigenvector row is never all zero (the first
    eigenvector is a non-zero constant)."""
    keep = (jnp.any(A_tgt != 0, axis=1) & jnp.any(A_src != 0, axis=1)).astype(A_tgt.dtype)[:, None]
    A_tgt, A_src = A_tgt * keep, A_src * keep
    G = A_tgt.T @ A_tgt
    return jnp.linalg.solve(G + 1e-8 * jnp.eye(G.shape[0]), A_tgt.T @ A_src)


def gt_six_maps(lm_m, sym_m, lm_n, sym_n) -> SixMaps:
    """Ground-truth six maps of one pair from eigenvectors at landmarks (docs/method.md §3, Ground truth).

    ``lm_x``: ``(L, k)`` = Phi_x[x.vts]; ``sym_x``: ``(L, k)`` = Phi_x[x.sym.vts]; rows of
    masked landmarks are zero and enter no map.
    """
    return SixMaps(
        direct_mn=_lstsq_fmap(lm_n, lm_m),
        direct_nm=_lstsq_fmap(lm_m, lm_n),
        symmetric_mn=_lstsq_fmap(sym_n, lm_m),
        symmetric_nm=_lstsq_fmap(sym_m, lm_n),
        self_m=_lstsq_fmap(sym_m, lm_m),
        self_n=_lstsq_fmap(sym_n, lm_n),
    )


def gather_gt(gt: tuple, im, in_) -> tuple:
    """A batch's ground truth from the bank's (:func:`dfmjax.train.gt_arrays`): ``(lm_m, sym_m,
    lm_n, sym_n)`` ``(B, L, k)`` landmark eigenvectors, then, with the point loss, ``(vts_m,
    sym_m, vts_n, sym_n)`` ``(B, L)`` landmark vertices; ``im``, ``in_``: ``(B,)`` bank rows."""
    out = ()
    for a, b in zip(gt[::2], gt[1::2]):  # (lm_evecs, sym_evecs), then (lm_index, sym_index)
        out += (a[im], b[im], a[in_], b[in_])
    return out


#: How a step maps its pairs (:func:`make_bank_step`): ``"accumulate"`` (one device: each
#: pair's loss and gradient in turn, summed in a scan's carry), ``"scan"`` (:func:`jax.lax.map`
#: of the loss, differentiated as a whole) or ``"vmap"`` (a mesh-sharded step).
PAIR_MAPS = ("accumulate", "scan", "vmap")


def map_pairs(fn: Callable, *batches, pair_map: str = "scan"):
    """``fn`` over the leading (pair) axis of ``batches``, outputs stacked on that axis.

    ``pair_map``: ``"scan"`` (:func:`jax.lax.map`: one pair after the other, unbatched
    products) or ``"vmap"`` (:func:`jax.vmap`: what a mesh-sharded step needs, so the
    partitioner can split the pairs over the devices). The two agree to float rounding.
    """
    if pair_map not in ("scan", "vmap"):
        raise ValueError(f"map_pairs: pair_map must be 'scan' or 'vmap', got {pair_map!r}")
    if pair_map == "vmap":
        return jax.vmap(fn)(*batches)
    return jax.lax.map(lambda xs: fn(*xs), batches)


def _pair_loss_parts(cfg: TrainConfig):
    """``(prepare, pair_loss)``: the batch's loss is the mean over its pairs of ``pair_loss``.

    ``prepare(rec_m, rec_n, gt, key) -> (rec_m, rec_n, gt, keys)`` augments the batch (the
    augmentation does not depend on the parameters) and draws one key per pair;
    ``pair_loss(params, rm, rn, gt_i, key_i) -> scalar`` is ONE pair's loss (the spectral
    loss, plus :mod:`dfmjax.point_loss` weighted by ``cfg.point_weight`` when it is set, or
    :mod:`dfmjax.unsupervised`'s weighted terms, which ignore ``gt_i``).
    """
    mcfg = cfg.model
    mod = mcfg.backbone_module()
    bcfg = mcfg.backbone_config()

    def augment(rec_m, rec_n, key):
        if not cfg.augment:
            return rec_m, rec_n
        b = rec_m["mask"].shape[0]
        keys = jax.random.split(key, 2 * b)
        aug = jax.vmap(lambda r, k: mod.augment(r, k, bcfg))
        return aug(rec_m, keys[:b]), aug(rec_n, keys[b:])

    if cfg.supervised and not cfg.point_weight:
        def prepare(rec_m, rec_n, gt, key):
            rec_m, rec_n = augment(rec_m, rec_n, key)
            return rec_m, rec_n, gt, jnp.zeros((rec_m["mask"].shape[0],), jnp.uint32)

        def pair_loss(params, rm, rn, gt_i, key_i):
            del key_i
            return spectral_loss(pair_fmaps(params, mcfg, rm, rn), gt_i)

        return prepare, pair_loss

    def prepare_keyed(rec_m, rec_n, gt, key):  # augmentation, then one key per pair for the loss
        k_aug, k_loss = jax.random.split(key)
        rec_m, rec_n = augment(rec_m, rec_n, k_aug)
        return rec_m, rec_n, gt, jax.random.split(k_loss, rec_m["mask"].shape[0])

    if cfg.supervised:  # the spectral loss plus the point loss on the same features
        from dfmjax.point_loss import pair_point_loss

        def pair_loss(params, rm, rn, gt_i, key_i):
            maps, index = gt_i
            fm, fn = shape_features(params, mcfg, rm), shape_features(params, mcfg, rn)
            point = pair_point_loss(fm, fn, rm["mask"], rn["mask"], index, key_i, cfg.point_samples,
                                    cfg.point_temperature)
            return spectral_loss(pair_fmaps_from_features(mcfg, rm, rn, fm, fn), maps) + cfg.point_weight * point

        return prepare_keyed, pair_loss

    ucfg = UnsupervisedConfig.from_items(cfg.loss_cfg)

    def prepare(rec_m, rec_n, gt, key):
        return prepare_keyed(rec_m, rec_n, None, key)

    def pair_loss(params, rm, rn, gt_i, key_i):
        del gt_i
        fm, fn = shape_features(params, mcfg, rm), shape_features(params, mcfg, rn)
        _, terms = pair_terms(fm, fn, rm, rn, mcfg.k, mcfg.lam, ucfg, key_i)
        return weighted_total(terms, ucfg)

    return prepare, pair_loss


def _check_pair_map(pair_map: str) -> None:
    if pair_map not in PAIR_MAPS:
        raise ValueError(f"pair_map must be one of {PAIR_MAPS}, got {pair_map!r}")


def make_loss_fn(cfg: TrainConfig, pair_map: str = "accumulate") -> Callable:
    """``loss(params, rec_m, rec_n, gt, key) -> scalar``: the mean loss over a batch of pairs
    (the spectral loss, or the unsupervised one, which ignores ``gt``; ``pair_map``: how the
    pairs are mapped, :data:`PAIR_MAPS`; a loss alone is mapped by ``"accumulate"`` as by
    ``"scan"``)."""
    _check_pair_map(pair_map)
    prepare, pair_loss = _pair_loss_parts(cfg)
    form = "scan" if pair_map == "accumulate" else pair_map

    def loss_fn(params, rec_m, rec_n, gt, key):
        batch = prepare(rec_m, rec_n, gt, key)
        return jnp.mean(map_pairs(lambda rm, rn, g, k: pair_loss(params, rm, rn, g, k), *batch, pair_map=form))

    return loss_fn


def _loss_and_grads_fn(cfg: TrainConfig, pair_map: str) -> Callable:
    """``(params, rec_m, rec_n, gt, key) -> (loss, grads)`` of :func:`make_loss_fn`.

    ``"accumulate"``: a :func:`jax.lax.scan` over the pairs whose body takes ONE pair's loss
    and gradient and adds them to the carry, so the backward pass never stores the
    activations of every pair (what ``"scan"``'s backward does, with a dynamic-update-slice
    and a copy for each); the mean is taken at the end. The other forms differentiate the
    mapped loss as a whole."""
    _check_pair_map(pair_map)
    if pair_map != "accumulate":
        return jax.value_and_grad(make_loss_fn(cfg, pair_map))
    prepare, pair_loss = _pair_loss_parts(cfg)
    one = jax.value_and_grad(pair_loss)

    def loss_and_grads(params, rec_m, rec_n, gt, key):
        batch = prepare(rec_m, rec_n, gt, key)
        b = batch[0]["mask"].shape[0]

        def body(carry, xs):
            loss, grads = one(params, *xs)
            return (carry[0] + loss, jax.tree_util.tree_map(jnp.add, carry[1], grads)), None

        zero = (jnp.zeros((), jnp.float32), jax.tree_util.tree_map(jnp.zeros_like, params))
        (total, grads), _ = jax.lax.scan(body, zero, batch)
        return total / b, jax.tree_util.tree_map(lambda g: g / b, grads)

    return loss_and_grads


def _all_finite(tree) -> jax.Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)


def _guarded_update(cfg: TrainConfig, optimizer: optax.GradientTransformation, pair_map: str = "accumulate") -> Callable:
    """``(params, opt_state, rec_m, rec_n, lm, key) -> (params, opt_state, loss, finite)``.

    ``finite``: the loss and every gradient are finite; when not, the returned parameters
    and optimiser state are the inputs (the update is refused inside the step)."""
    loss_and_grads = _loss_and_grads_fn(cfg, pair_map)

    def update(params, opt_state, rec_m, rec_n, lm, key):
        gt = jax.vmap(gt_six_maps)(*lm[:4]) if cfg.supervised else None
        if cfg.point_weight:  # (maps, landmark vertices) per pair
            gt = (gt, lm[4:])
        loss, grads = loss_and_grads(params, rec_m, rec_n, gt, key)
        finite = jnp.isfinite(loss) & _all_finite(grads)
        updates, new_opt = optimizer.update(grads, opt_state, params)
        new_params = optax.apply_updates(params, updates)
        keep = lambda new, old: jnp.where(finite, new, old)  # noqa: E731
        return (jax.tree_util.tree_map(keep, new_params, params), jax.tree_util.tree_map(keep, new_opt, opt_state),
                loss, finite)

    return update


def train_step_fn(cfg: TrainConfig, optimizer: optax.GradientTransformation, pair_map: str = "accumulate") -> Callable:
    """The (not yet compiled) step ``(params, opt_state, rec_m, rec_n, lm, key) -> (params, opt_state, loss)``
    on host batches (:func:`batch_for_step`); a non-finite step leaves the state unchanged.

    ``lm`` is the tuple ``(lm_m, sym_m, lm_n, sym_n)`` of ``(B, L, k)`` landmark eigenvectors
    (``()`` for the unsupervised loss). :func:`bank_step_fn` is the faster form used by :func:`train`.
    ``pair_map``: how the pairs are mapped (:func:`map_pairs`; ``"vmap"`` for a mesh-sharded step).
    """
    update = _guarded_update(cfg, optimizer, pair_map)

    def step(params, opt_state, rec_m, rec_n, lm, key):
        return update(params, opt_state, rec_m, rec_n, lm, key)[:3]

    return step


def make_train_step(cfg: TrainConfig, optimizer: optax.GradientTransformation) -> Callable:
    """:func:`train_step_fn`, jit-compiled (one device)."""
    return jax.jit(train_step_fn(cfg, optimizer))


def bank_step_fn(cfg: TrainConfig, optimizer: optax.GradientTransformation, pair_map: str = "accumulate") -> Callable:
    """The (not yet compiled) step on a device-resident bank.

    ``(params, opt_state, bank, idx, key) -> (params, opt_state, loss, finite)`` with
    ``bank`` from :func:`device_bank` (``{"records": {name: (S, ...)}, "lm": (lm, sym) or ()}``),
    ``idx (B, 2) int32`` the step's pairs (:func:`step_pairs`) and ``key`` the step's key.
    The records of the pairs are gathered inside the step; ``finite`` is False when the
    loss or a gradient is not finite, and then the state is returned unchanged.
    ``pair_map``: how the pairs are mapped (:func:`map_pairs`).
    """
    update = _guarded_update(cfg, optimizer, pair_map)

    def step(params, opt_state, bank, idx, key):
        im, in_ = idx[:, 0], idx[:, 1]
        rec_m = jax.tree_util.tree_map(lambda a: a[im], bank["records"])
        rec_n = jax.tree_util.tree_map(lambda a: a[in_], bank["records"])
        return update(params, opt_state, rec_m, rec_n, gather_gt(bank["lm"], im, in_), key)

    return step


def make_bank_step(cfg: TrainConfig, optimizer: optax.GradientTransformation, mesh=None) -> Callable:
    """:func:`bank_step_fn` jit-compiled: for one device, or sharded over ``mesh``
    (:func:`dfmjax.distributed.make_sharded_train_step`: the pair indices split over the
    ``"data"`` axis, everything else replicated)."""
    if mesh is None:
        return jax.jit(bank_step_fn(cfg, optimizer))
    fn = bank_step_fn(cfg, optimizer, pair_map="vmap")
    if cfg.batch_pairs % mesh.size:
        raise DfmError(f"batch_pairs={cfg.batch_pairs} is not divisible by the mesh's {mesh.size} devices")
    return dist.make_sharded_train_step(fn, mesh, n_args=5, batch_args=(3,), n_out=4)
