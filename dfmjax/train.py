"""Training: the spectral loss through the six maps, Adam, checkpoints that resume exactly.

Determinism and exact resumption come from deriving everything random from
``(seed, step)``: the pairs of step ``s`` are drawn by
``numpy.random.default_rng([seed, s])`` and the augmentation key is
``jax.random.fold_in(PRNGKey(seed), s)``. A run killed after its checkpoint at
step ``s`` and restarted in the same workdir therefore replays steps ``s+1...``
exactly as the uninterrupted run would (``history.jsonl`` is cut back to step ``s``
on resume, so no step is recorded twice).

Speed: the whole training bank is put on the device once (:func:`device_bank`) and
the jit-compiled step (:func:`dfmjax.train_step.make_bank_step`) receives only the step's
``(B, 2)`` pair indices and gathers the records itself; the step compiles once per run and
accumulates its pairs' gradients one pair at a time (:mod:`dfmjax.train_step`).

Faults: every step reports whether its loss and gradients are finite; a non-finite
step's update is not applied (the parameters and optimiser state stay those of the
step before) and the run stops with :class:`TrainingDiverged` naming the step.

Checkpoint I/O lives in :mod:`dfmjax.checkpoint` (``load_params`` and friends are
re-exported here for existing callers).
"""

from __future__ import annotations

import faulthandler
import json
import os
import sys
import threading
import time
from typing import Any, Callable, Dict, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

# the step lives in dfmjax.train_step; re-exported here for existing callers
from dfmjax.train_step import (PAIR_MAPS, bank_step_fn, gather_gt, gt_six_maps, make_bank_step,  # noqa: F401
                               make_loss_fn, make_train_step, map_pairs, train_step_fn)
from dfmjax import distributed as dist
from dfmjax.batching import ShapeBank, build_bank
from dfmjax.cache import atomic_write_text, read_json_lines
from dfmjax.checkpoint import (
    committed_steps, fault_point, load_params, manager, read_config, restore_checkpoint, save_checkpoint, write_config,
)
from dfmjax.datasets import ShapeDataset, shape_class
from dfmjax.errors import DfmError
from dfmjax.model import init_params
from dfmjax.train_config import TrainConfig
from dfmjax.unsupervised import orientation_tensor

__all__ = ["TrainConfig", "TrainingDiverged", "gt_six_maps", "make_optimizer", "make_train_step", "train_step_fn",
           "bank_step_fn", "make_bank_step", "map_pairs", "PAIR_MAPS", "device_bank", "commit_state", "step_pairs", "sample_pairs", "pair_groups", "batch_for_step", "train",
           "load_params", "workdir_state", "check_workdir", "history_span_s", "best_validated_step"]

_manager = manager  # the old private name (tests, scripts)


class TrainingDiverged(DfmError, FloatingPointError):
    """A training step produced a non-finite loss or gradient (its update was not applied)."""


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    """Adam with the learning rate decayed exponentially from ``lr`` to ``lr_end``."""
    sched = optax.exponential_decay(cfg.lr, transition_steps=max(cfg.steps, 1), decay_rate=cfg.lr_end / cfg.lr)
    return optax.adam(sched)


def sample_pairs(n_shapes: int, batch_pairs: int, seed: int, step: int,
                 groups: Optional[np.ndarray] = None) -> np.ndarray:
    """``(batch_pairs, 2)`` indices of ordered pairs of distinct shapes for one step.

    ``groups``: ``(n_shapes,) int`` class of each shape (:func:`pair_groups`), or ``None``:
    both shapes of a pair then come from one class; shapes alone in theirs are not drawn."""
    rng = np.random.default_rng([seed, step])
    if groups is None:
        a = rng.integers(0, n_shapes, batch_pairs)
        b = (a + rng.integers(1, n_shapes, batch_pairs)) % n_shapes
        return np.stack([a, b], axis=1)
    _, cls, count = np.unique(groups, return_inverse=True, return_counts=True)  # (n,) class rank of each shape
    order = np.argsort(cls, kind="stable")  # shapes listed class by class
    start = np.cumsum(count) - count  # where each class begins in ``order``
    eligible = np.flatnonzero(count[cls] >= 2)
    a = eligible[rng.integers(0, eligible.size, batch_pairs)]
    pos = np.argsort(order)[a] - start[cls[a]]  # a's place within its class
    b = order[start[cls[a]] + (pos + rng.integers(1, count[cls[a]])) % count[cls[a]]]
    return np.stack([a, b], axis=1)


def pair_groups(names: Sequence[str], mode: str) -> Optional[np.ndarray]:
    """``(n,) int`` class of each shape for :attr:`TrainConfig.pair_groups` ``mode``
    (``"class"``: the name without its trailing digits), or ``None`` for ``""`` (any pair).
    Raises :class:`DfmError` when no class holds two shapes."""
    if not mode:
        return None
    uniq, groups = np.unique([shape_class(n) for n in names], return_inverse=True)
    if np.bincount(groups).max() < 2:
        raise DfmError(f"pair_groups={mode!r}: no class of the training split holds two shapes "
                       f"(classes: {', '.join(map(str, uniq[:8]))})")
    return groups


def device_bank(bank: ShapeBank, cfg: TrainConfig, mesh=None) -> Dict[str, Any]:
    """The bank's arrays on the device, once (``mesh``: replicated on every device of it)."""
    if cfg.supervised and bank.lm_evecs is None:
        raise DfmError("supervised training needs a bank with ground truth (build_bank(..., with_gt=True))")
    tree = {"records": dict(bank.records), "lm": gt_arrays(bank, cfg)}
    if mesh is None:
        return jax.device_put(tree)
    return dist.replicate(tree, mesh)


def gt_arrays(bank: ShapeBank, cfg: TrainConfig) -> tuple:
    """The bank's ground truth a step reads: ``(lm_evecs, sym_evecs)``, then ``(lm_index,
    sym_index)`` with the point loss (``cfg.point_weight``); ``()`` unsupervised."""
    if not cfg.supervised:
        return ()
    return (bank.lm_evecs, bank.sym_evecs) + ((bank.lm_index, bank.sym_index) if cfg.point_weight else ())


def commit_state(tree):
    """``tree`` committed to this process's first device, as the jitted step's outputs are.

    A freshly initialised optimiser state holds uncommitted scalars (Adam's step counts).
    Next to committed parameters (restored from a checkpoint, as in test-time adaptation)
    the step's outputs are committed, so step 2 saw arguments placed differently from step 1
    and compiled the whole step a second time (15-20 s for a 5k-vertex pair on 2 CPU
    cores). Committing the state up front makes every step see the same placement."""
    return jax.device_put(tree, jax.local_devices()[0])


def step_pairs(n_shapes: int, cfg: TrainConfig, step: int, rows: Optional[slice] = None,
               groups: Optional[np.ndarray] = None) -> np.ndarray:
    """``(B, 2) int32`` bank indices of step ``step``'s pairs (``rows``: this process's share;
    ``groups``: :func:`pair_groups` of the bank's names under ``cfg.pair_groups``)."""
    idx = sample_pairs(n_shapes, cfg.batch_pairs, cfg.seed, step, groups).astype(np.int32)
    return idx if rows is None else idx[rows]


def batch_for_step(bank: ShapeBank, cfg: TrainConfig, step: int, rows: Optional[slice] = None):
    """The host arrays of one step: records of M and N and landmark eigenvectors
    (for :func:`train_step_fn`; :func:`train` gathers on the device instead).

    ``rows``: only these pairs of the step's batch (a process's share in a multi-process run).
    """
    idx = step_pairs(len(bank.names), cfg, step, rows, pair_groups(bank.names, cfg.pair_groups))
    rec_m, rec_n = bank.take(idx[:, 0]), bank.take(idx[:, 1])
    return rec_m, rec_n, gather_gt(gt_arrays(bank, cfg), idx[:, 0], idx[:, 1])


# ---------------------------------------------------------------------------------------
# The workdir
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


def workdir_state(workdir: str, cfg: TrainConfig) -> str:
    """``"new"`` (no config.json), ``"resume"`` (same config), ``"replace"`` (another config
    but no checkpoint to continue: the run never got going); refuses another config with checkpoints.
    Reads only ``config.json`` and the names under ``checkpoints/`` (no JAX work), so a script
    calls it before any pre-processing."""
    if not os.path.isfile(os.path.join(workdir, "config.json")):
        return "new"
    try:
        old = read_config(workdir).identity()
    except DfmError:
        old = None
    new = cfg.identity()
    if old == new:
        return "resume"
    if not committed_steps(os.path.join(workdir, "checkpoints")):
        return "replace"
    if old is None:
        raise DfmError(f"{workdir}: its config.json cannot be read but the workdir holds checkpoints; "
                       "use a new --workdir")
    diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    raise DfmError(
        f"{workdir}: holds a run with a different config (differs in: {', '.join(diff)}); "
        "use a new --workdir or the same config to resume"
    )


_workdir_state = workdir_state  # the old private name


def check_workdir(workdir: str, cfg: TrainConfig) -> None:
    """Write the config into a new workdir (or one whose run never checkpointed), or refuse a
    different one in a workdir with checkpoints."""
    if _workdir_state(workdir, cfg) != "resume":
        write_config(workdir, cfg)


def _check_loop_args(cfg: TrainConfig, ckpt_every: int, log_every: int, val_every: int, stop_at: Optional[int],
                     keep_checkpoints: int = 2) -> None:
    for name, v in (("ckpt_every", ckpt_every), ("log_every", log_every), ("val_every", val_every),
                    ("keep_checkpoints", keep_checkpoints)):
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise DfmError(f"bad training argument ({name}): {v!r} must be an integer >= 1")
    if stop_at is not None and not 1 <= stop_at <= cfg.steps:
        raise DfmError(f"bad training argument (stop_at): {stop_at} must be in 1..{cfg.steps} (the run's steps)")


def _cut_history(path: str, last_step: int) -> None:
    """Drop the records of steps after ``last_step`` (logged after the checkpoint a resume starts from)
    and any line cut by a kill."""
    if not os.path.isfile(path):
        return
    with open(path) as f:
        n_lines = sum(1 for line in f if line.strip())
    keep = [rec for rec in read_json_lines(path) if int(rec.get("step", 0)) <= last_step]
    if len(keep) != n_lines:
        atomic_write_text(path, "".join(json.dumps(rec) + "\n" for rec in keep))


# ---------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------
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
    keep_checkpoints: int = 2,
):
    """Train (or resume) a run in ``workdir``; returns ``(params, history)``.

    ``config.json`` is written only once the arguments are checked, the bank is built and
    the parameters are initialised, so a rejected run leaves no config behind.

    Args:
      stop_at: stop after this step (for tests of kill-and-resume); default ``cfg.steps``.
      val_fn: ``val_fn(params, step) -> dict`` of validation figures, called every ``val_every``
        (on process 0 only, with host copies of the parameters).
      keep_checkpoints: how many of the latest checkpoint steps stay on disk (older ones are
        deleted as new ones are written); a run whose step is chosen afterwards by validation
        keeps one per validation, then deletes the others once the choice is made.
      data_parallel: shard the batch of pairs over a device mesh
        (:mod:`dfmjax.distributed`); default: on when ``jax.device_count() > 1``. Every
        process of a multi-process run (``jax.distributed``) calls ``train`` alike; each
        feeds only its rows of every batch, process 0 alone logs and writes the history.

    Raises:
      TrainingDiverged: a step's loss or gradient was not finite (that update was not applied).
    """
    _check_loop_args(cfg, ckpt_every, log_every, val_every, stop_at, keep_checkpoints)
    mesh = dist.resolve_data_parallel(data_parallel, cfg.batch_pairs)
    primary = dist.is_primary()
    if log is None:
        log = (lambda s: print(s, file=sys.stderr, flush=True)) if primary else (lambda s: None)
    state = _workdir_state(workdir, cfg)  # refuses a different config before any work
    if bank is None:
        ds = ShapeDataset(cfg.data_root)
        bank = build_bank(ds, ds.split(cfg.split), cfg.model, progress=progress,
                          with_gt=cfg.supervised, orient_fn=None if cfg.supervised else orientation_tensor)
    if len(bank.names) < 2:
        raise DfmError(f"{cfg.data_root}: training needs at least two shapes in split {cfg.split!r}")
    optimizer = make_optimizer(cfg)
    rec0 = {k: v[0] for k, v in bank.records.items()}
    params = init_params(jax.random.PRNGKey(cfg.seed), cfg.model, rec0)
    opt_state = optimizer.init(params)
    history_path = os.path.join(workdir, "history.jsonl")
    if state != "resume" and primary:
        write_config(workdir, cfg)
        if state == "replace" and os.path.isfile(history_path):
            os.remove(history_path)  # the records of a run with another config that never checkpointed
    mngr = manager(workdir, keep_checkpoints)
    start = 0
    if mngr.latest_step() is not None:
        start = int(mngr.latest_step())
        params, opt_state = restore_checkpoint(mngr, start, params, opt_state, mesh)
        log(f"resumed from step {start} in {workdir}")
    if primary:
        _cut_history(history_path, start)
    step_fn = make_bank_step(cfg, optimizer, mesh)
    dbank = device_bank(bank, cfg, mesh)
    rows = None
    if mesh is None:
        params, opt_state = commit_state((params, opt_state))
    else:
        params, opt_state = dist.replicate((params, opt_state), mesh)
        rows = dist.process_rows(cfg.batch_pairs, mesh)
        log(f"data-parallel: {cfg.batch_pairs} pairs/step over {mesh.size} devices "
            f"({jax.process_count()} process(es)); this process feeds pairs {rows.start}..{rows.stop - 1}")
    base_key = jax.random.PRNGKey(cfg.seed)
    last = stop_at if stop_at is not None else cfg.steps
    dog = _Watchdog(watchdog_s)
    t0, s0 = time.time(), start
    loss = float("nan")
    n_shapes = len(bank.names)
    groups = pair_groups(bank.names, cfg.pair_groups)
    try:
        for step in range(start + 1, last + 1):
            idx = step_pairs(n_shapes, cfg, step, rows, groups)
            idx = jnp.asarray(idx) if mesh is None else dist.shard_batch(idx, mesh, cfg.batch_pairs)
            params, opt_state, loss_j, finite = step_fn(params, opt_state, dbank, idx, jax.random.fold_in(base_key, step))
            if not bool(finite):  # every step: the update was refused inside the step
                bad = float(loss_j)
                what = f"loss {bad}" if not np.isfinite(bad) else "a gradient"
                raise TrainingDiverged(
                    f"training diverged (step {step}): {what} is not finite; that update was not applied "
                    f"(last checkpoint: step {mngr.latest_step() or 'none'})")
            dog.beat()
            fault_point("step", step)
            if step % log_every == 0 or step == last or step == start + 1:
                loss = float(loss_j)
                rate = (step - s0) / max(time.time() - t0, 1e-9)
                eta = (last - step) / max(rate, 1e-9)
                log(f"step {step}/{last}  loss {loss:.4f}  {rate:.2f} steps/s  ETA {eta / 60:.1f} min")
                if primary:
                    _append(history_path, {"step": step, "loss": loss, "time": time.time()})
            if val_fn is not None and primary and (step % val_every == 0 or step == last):
                figures = val_fn(params if mesh is None else dist.to_host(params), step)
                log(f"step {step}  validation ({cfg.val_split or cfg.split} pairs): " + ", ".join(f"{k} {v:.2f}" for k, v in figures.items()))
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
    times = [rec["time"] for rec in read_json_lines(os.path.join(workdir, "history.jsonl")) if "time" in rec]
    return float(max(times) - min(times)) if len(times) > 1 else None


def best_validated_step(workdir: str, steps: Optional[Sequence[int]] = None) -> Optional[Dict[str, Any]]:
    """The validation of ``<workdir>/history.jsonl`` with the lowest figure, among ``steps``
    (e.g. the committed checkpoint steps; ``None``: every validated step), or None when none was
    validated. The figure is ``label_free_loss`` for a label-free validation, else the ``direct``
    error (ground truth, raw maps). Returns ``{"step", "metric", "value"}``; a tie goes to the
    earlier step."""
    best = None
    for rec in read_json_lines(os.path.join(workdir, "history.jsonl")):
        val = rec.get("val")
        if not val or (steps is not None and rec["step"] not in steps):
            continue
        metric = "label_free_loss" if "label_free_loss" in val else "direct"
        if metric in val and (best is None or val[metric] < best["value"]):
            best = {"step": int(rec["step"]), "metric": metric, "value": float(val[metric])}
    return best


def _append(path: str, record: Dict[str, Any]) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")
