"""Training: the spectral loss through the six maps, Adam, checkpoints that resume exactly.

Determinism and exact resumption come from deriving everything random from
``(seed, step)``: the pairs of step ``s`` are drawn by
``numpy.random.default_rng([seed, s])`` and the augmentation key is
``jax.random.fold_in(PRNGKey(seed), s)``. A run killed after its checkpoint at
step ``s`` and restarted in the same workdir therefore replays steps ``s+1...``
exactly as the uninterrupted run would.
"""

from __future__ import annotations

import dataclasses
import faulthandler
import json
import os
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dfmjax.batching import ShapeBank, build_bank
from dfmjax.cache import atomic_write_text
from dfmjax.errors import DfmError
from dfmjax.fmaps import SixMaps
from dfmjax.losses import batched_spectral_loss
from dfmjax.model import ModelConfig, init_params, pair_fmaps

__all__ = ["TrainConfig", "gt_six_maps", "make_optimizer", "make_train_step", "train_step_fn", "sample_pairs", "train"]


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run. The defaults are the paper's (Section 3.2; docs/method.md §3).

    Attributes:
      model: network and functional-map layer.
      data_root: dataset root in the off+vts layout.
      split: which split to draw training pairs from.
      batch_pairs: shape pairs per step (paper: 4).
      steps: optimisation steps (paper: 10,000).
      lr, lr_end: Adam learning rate, decayed exponentially from lr to lr_end over ``steps``.
      seed: the one seed everything random derives from.
      augment: random rotation about the up axis + anisotropic scaling.
      n_val_pairs: training-split pairs scored periodically (never the test split).
    """

    model: ModelConfig = ModelConfig()
    data_root: str = "../shared/data/FAUST_r"
    split: str = "train"
    batch_pairs: int = 4
    steps: int = 10_000
    lr: float = 1e-3
    lr_end: float = 1e-4
    seed: int = 0
    augment: bool = True
    n_val_pairs: int = 4

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        d["model"] = json.loads(self.model.to_json())
        return d

    @staticmethod
    def from_dict(d: Dict[str, Any]) -> "TrainConfig":
        d = dict(d)
        d["model"] = ModelConfig.from_json(json.dumps(d["model"]))
        return TrainConfig(**d)

    def identity(self) -> Dict[str, Any]:
        """What must match for a workdir to be resumed (data_root compared by path)."""
        d = self.to_dict()
        d["data_root"] = os.path.abspath(d["data_root"])
        return d


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """Adam with the learning rate decayed exponentially from ``lr`` to ``lr_end``."""
    sched = optax.exponential_decay(cfg.lr, transition_steps=max(cfg.steps, 1), decay_rate=cfg.lr_end / cfg.lr)
    return optax.adam(sched)


def sample_pairs(n_shapes: int, batch_pairs: int, seed: int, step: int) -> np.ndarray:
    """``(batch_pairs, 2)`` indices of ordered pairs of distinct shapes for one step."""
    rng = np.random.default_rng([seed, step])
    a = rng.integers(0, n_shapes, batch_pairs)
    b = (a + rng.integers(1, n_shapes, batch_pairs)) % n_shapes
    return np.stack([a, b], axis=1)


def _lstsq_fmap(A_tgt: jax.Array, A_src: jax.Array) -> jax.Array:
    """``pinv(A_tgt) @ A_src`` for ``(L, k)`` landmark eigenvector matrices (normal equations)."""
    G = A_tgt.T @ A_tgt
    return jnp.linalg.solve(G + 1e-8 * jnp.eye(G.shape[0]), A_tgt.T @ A_src)


def gt_six_maps(lm_m, sym_m, lm_n, sym_n) -> SixMaps:
    """Ground-truth six maps of one pair from eigenvectors at landmarks (docs/method.md §3, Ground truth).

    ``lm_x``: ``(L, k)`` = Phi_x[x.vts]; ``sym_x``: ``(L, k)`` = Phi_x[x.sym.vts].
    """
    return SixMaps(
        direct_mn=_lstsq_fmap(lm_n, lm_m),
        direct_nm=_lstsq_fmap(lm_m, lm_n),
        symmetric_mn=_lstsq_fmap(sym_n, lm_m),
        symmetric_nm=_lstsq_fmap(sym_m, lm_n),
        self_m=_lstsq_fmap(sym_m, lm_m),
        self_n=_lstsq_fmap(sym_n, lm_n),
    )


def make_loss_fn(cfg: TrainConfig) -> Callable:
    """``loss(params, rec_m, rec_n, gt, key) -> scalar`` mean spectral loss over a batch of pairs."""
    mcfg = cfg.model
    mod = mcfg.backbone_module()
    bcfg = mcfg.backbone_config()

    def loss_fn(params, rec_m, rec_n, gt: SixMaps, key):
        if cfg.augment:
            b = rec_m["mask"].shape[0]
            keys = jax.random.split(key, 2 * b)

            def aug(rec, k):
                return mod.augment(rec, k, bcfg)

            rec_m = jax.vmap(aug)(rec_m, keys[:b])
            rec_n = jax.vmap(aug)(rec_n, keys[b:])
        pred = jax.vmap(pair_fmaps, in_axes=(None, None, 0, 0))(params, mcfg, rec_m, rec_n)
        return batched_spectral_loss(pred, gt)

    return loss_fn


def train_step_fn(cfg: TrainConfig, optimizer: optax.GradientTransformation) -> Callable:
    """The (not yet compiled) step ``(params, opt_state, rec_m, rec_n, lm, key) -> (params, opt_state, loss)``.

    ``lm`` is the tuple ``(lm_m, sym_m, lm_n, sym_n)`` of ``(B, L, k)`` landmark eigenvectors.
    """
    loss_fn = make_loss_fn(cfg)

    def step(params, opt_state, rec_m, rec_n, lm, key):
        gt = jax.vmap(gt_six_maps)(*lm)
        loss, grads = jax.value_and_grad(loss_fn)(params, rec_m, rec_n, gt, key)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    return step


def make_train_step(cfg: TrainConfig, optimizer: optax.GradientTransformation) -> Callable:
    """:func:`train_step_fn`, jit-compiled (one device; see
    :func:`dfmjax.distributed.make_sharded_train_step` for a mesh)."""
    return jax.jit(train_step_fn(cfg, optimizer))


def batch_for_step(bank: ShapeBank, cfg: TrainConfig, step: int, rows: Optional[slice] = None):
    """The host arrays of one step: records of M and N and landmark eigenvectors.

    ``rows``: only these pairs of the step's batch (a process's share in a multi-process run).
    """
    idx = sample_pairs(len(bank.names), cfg.batch_pairs, cfg.seed, step)
    if rows is not None:
        idx = idx[rows]
    rec_m, rec_n = bank.take(idx[:, 0]), bank.take(idx[:, 1])
    lm = (bank.lm_evecs[idx[:, 0]], bank.sym_evecs[idx[:, 0]], bank.lm_evecs[idx[:, 1]], bank.sym_evecs[idx[:, 1]])
    return rec_m, rec_n, lm


# ---------------------------------------------------------------------------------------
# Checkpoints (orbax, atomic: orbax writes a temporary directory and renames it)
# ---------------------------------------------------------------------------------------
def _manager(workdir: str, keep: int = 2):
    import orbax.checkpoint as ocp

    return ocp.CheckpointManager(
        os.path.join(os.path.abspath(workdir), "checkpoints"),
        options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=False),
    )


def save_checkpoint(mngr, step: int, params, opt_state) -> None:
    import orbax.checkpoint as ocp

    mngr.save(step, args=ocp.args.StandardSave({"params": params, "opt_state": opt_state}), force=True)
    mngr.wait_until_finished()


def restore_checkpoint(mngr, step: int, params_like, opt_state_like):
    import orbax.checkpoint as ocp

    abstract = jax.tree_util.tree_map(
        lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype) if hasattr(x, "shape") else x,
        {"params": params_like, "opt_state": opt_state_like},
    )
    out = mngr.restore(step, args=ocp.args.StandardRestore(abstract))
    return out["params"], out["opt_state"]


def load_params(checkpoint: str):
    """Load ``(TrainConfig, params)`` from a workdir (latest step) or a ``checkpoints/<step>`` dir."""
    import orbax.checkpoint as ocp

    path = os.path.abspath(checkpoint)
    workdir = path
    step = None
    # a "<workdir>/checkpoints/<step>" folder (not a workdir that happens to sit in a folder named checkpoints)
    if (os.path.basename(os.path.dirname(path)) == "checkpoints" and os.path.basename(path).isdigit()
            and not os.path.isfile(os.path.join(path, "config.json"))):
        workdir, step = os.path.dirname(os.path.dirname(path)), int(os.path.basename(path))
    cfg_path = os.path.join(workdir, "config.json")
    if not os.path.isfile(cfg_path):
        raise DfmError(f"{checkpoint}: not a dfmjax checkpoint (no config.json in {workdir})")
    try:
        with open(cfg_path) as f:
            cfg = TrainConfig.from_dict(json.load(f))
    except Exception as e:
        raise DfmError(f"{cfg_path}: unreadable training config ({e})") from None
    mngr = _manager(workdir)
    step = mngr.latest_step() if step is None else step
    if step is None:
        raise DfmError(f"{checkpoint}: workdir holds no checkpoint yet")
    from dfmjax import distributed as dist

    try:
        if dist.is_multiprocess():  # every process restores alike, onto its own device
            restored = dist.restore_on_local_device(mngr, step)
        else:
            try:
                restored = mngr.restore(step, args=ocp.args.StandardRestore())
            except ValueError:  # saved on another device topology (a mesh, several processes)
                restored = dist.restore_on_local_device(mngr, step)
    except Exception as e:
        raise DfmError(f"{checkpoint}: cannot restore step {step} ({type(e).__name__}: {e})") from None
    params = jax.tree_util.tree_map(jnp.asarray, restored["params"])
    return cfg, params, step


# ---------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------
class _Watchdog:
    """Exit the process (status 3) if no step finishes for ``timeout`` seconds (a hung XLA run)."""

    def __init__(self, timeout: float):
        self.timeout = timeout
        self.last = time.time()
        self._stop = threading.Event()
        if timeout > 0:
            threading.Thread(target=self._run, daemon=True).start()

    def beat(self):
        self.last = time.time()

    def stop(self):
        self._stop.set()

    def _run(self):
        while not self._stop.wait(5.0):
            if time.time() - self.last > self.timeout:
                sys.stderr.write(f"\nwatchdog: no training step for {self.timeout:.0f} s; dumping stacks and exiting\n")
                faulthandler.dump_traceback(file=sys.stderr)
                os._exit(3)


def check_workdir(workdir: str, cfg: TrainConfig) -> None:
    """Write the config into a new workdir, or refuse a different one in an existing workdir."""
    path = os.path.join(workdir, "config.json")
    if os.path.isfile(path):
        with open(path) as f:
            old = TrainConfig.from_dict(json.load(f)).identity()
        new = cfg.identity()
        if old != new:
            diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
            raise DfmError(
                f"{workdir}: holds a run with a different config (differs in: {', '.join(diff)}); "
                "use a new --workdir or the same config to resume"
            )
    else:
        os.makedirs(workdir, exist_ok=True)
        atomic_write_text(path, json.dumps(cfg.to_dict(), indent=2, sort_keys=True))


def train(
    cfg: TrainConfig,
    workdir: str,
    ckpt_every: int = 200,
    log_every: int = 20,
    val_every: int = 500,
    stop_at: Optional[int] = None,
    watchdog_s: float = 900.0,
    progress: bool = True,
    log: Callable[[str], None] = None,
    bank: Optional[ShapeBank] = None,
    val_fn: Optional[Callable] = None,
    data_parallel: Optional[bool] = None,
):
    """Train (or resume) a run in ``workdir``; returns ``(params, history)``.

    Args:
      stop_at: stop after this step (for tests of kill-and-resume); default ``cfg.steps``.
      val_fn: ``val_fn(params, step) -> dict`` of validation figures, called every ``val_every``
        (on process 0 only, with host copies of the parameters).
      data_parallel: shard the batch of pairs over a device mesh
        (:mod:`dfmjax.distributed`); default: on when ``jax.device_count() > 1``. Every
        process of a multi-process run (``jax.distributed``) calls ``train`` alike; each
        feeds only its rows of every batch, process 0 alone logs and writes the history.
    """
    from dfmjax import distributed as dist
    from dfmjax.datasets import ShapeDataset

    mesh = dist.resolve_data_parallel(data_parallel, cfg.batch_pairs)
    primary = dist.is_primary()
    if log is None:
        log = (lambda s: print(s, file=sys.stderr, flush=True)) if primary else (lambda s: None)
    check_workdir(workdir, cfg)
    if bank is None:
        ds = ShapeDataset(cfg.data_root)
        bank = build_bank(ds, ds.split(cfg.split), cfg.model, progress=progress)
    if len(bank.names) < 2:
        raise DfmError(f"{cfg.data_root}: training needs at least two shapes in split {cfg.split!r}")
    optimizer = make_optimizer(cfg)
    rec0 = {k: v[0] for k, v in bank.records.items()}
    params = init_params(jax.random.PRNGKey(cfg.seed), cfg.model, rec0)
    opt_state = optimizer.init(params)
    mngr = _manager(workdir)
    start = 0
    if mngr.latest_step() is not None:
        start = int(mngr.latest_step())
        if mesh is None:
            params, opt_state = restore_checkpoint(mngr, start, params, opt_state)
        else:
            params, opt_state = dist.restore_replicated(mngr, start, params, opt_state, mesh)
        log(f"resumed from step {start} in {workdir}")
    if mesh is None:
        step_fn = make_train_step(cfg, optimizer)
        rows = None
    else:
        step_fn = dist.make_sharded_train_step(cfg, optimizer, mesh)
        params, opt_state = dist.replicate((params, opt_state), mesh)
        rows = dist.process_rows(cfg.batch_pairs, mesh)
        log(f"data-parallel: {cfg.batch_pairs} pairs/step over {mesh.size} devices "
            f"({jax.process_count()} process(es)); this process feeds pairs {rows.start}..{rows.stop - 1}")
    base_key = jax.random.PRNGKey(cfg.seed)
    last = stop_at if stop_at is not None else cfg.steps
    history_path = os.path.join(workdir, "history.jsonl")
    dog = _Watchdog(watchdog_s)
    t0, s0 = time.time(), start
    loss = float("nan")
    try:
        for step in range(start + 1, last + 1):
            rec_m, rec_n, lm = batch_for_step(bank, cfg, step, rows)
            if mesh is not None:
                rec_m, rec_n, lm = dist.shard_batch((rec_m, rec_n, lm), mesh, cfg.batch_pairs)
            params, opt_state, loss_j = step_fn(params, opt_state, rec_m, rec_n, lm, jax.random.fold_in(base_key, step))
            dog.beat()
            if step % log_every == 0 or step == last or step == start + 1:
                loss = float(loss_j)
                if not np.isfinite(loss):
                    raise FloatingPointError(f"loss became {loss} at step {step}")
                rate = (step - s0) / max(time.time() - t0, 1e-9)
                eta = (last - step) / max(rate, 1e-9)
                log(f"step {step}/{last}  loss {loss:.4f}  {rate:.2f} steps/s  ETA {eta / 60:.1f} min")
                if primary:
                    _append(history_path, {"step": step, "loss": loss, "time": time.time()})
            if val_fn is not None and primary and (step % val_every == 0 or step == last):
                figures = val_fn(params if mesh is None else dist.to_host(params), step)
                log(f"step {step}  validation (train-split pairs): " + ", ".join(f"{k} {v:.2f}" for k, v in figures.items()))
                _append(history_path, {"step": step, "val": figures})
            if step % ckpt_every == 0 or step == last:
                if mesh is None:
                    save_checkpoint(mngr, step, params, opt_state)
                else:  # host copies: the checkpoint restores on any topology (all processes take part)
                    save_checkpoint(mngr, step, *dist.to_host((params, opt_state)))
    finally:
        dog.stop()
    if mesh is not None:
        params = jax.tree_util.tree_map(jnp.asarray, dist.to_host(params))
    return params, {"last_loss": float(loss), "last_step": last}


def history_span_s(workdir: str) -> Optional[float]:
    """Seconds between the first and the last logged step of ``<workdir>/history.jsonl``
    (resumes included), or None when fewer than two steps were logged."""
    path = os.path.join(workdir, "history.jsonl")
    if not os.path.isfile(path):
        return None
    times = []
    with open(path) as f:
        for line in f:
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if "time" in rec:
                times.append(rec["time"])
    return float(max(times) - min(times)) if len(times) > 1 else None


def _append(path: str, record: Dict[str, Any]) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
