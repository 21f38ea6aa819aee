r"""The train command: train (or resume) the dual Siamese deep functional map in a workdir.

Installed as ``dfmjax-train`` and run by ``experiments/train.py`` (the same flags)::

  dfmjax-train --config faust_wks --workdir runs/faust_wks                     # a shipped config
  dfmjax-train --config unsupervised --data_root my_meshes/ --workdir runs/mine  # your own meshes
  python experiments/train.py --config experiments/configs/faust_cpu.py --workdir runs/faust_cpu

``--config`` is a Python file defining ``get_config() -> TrainConfig`` or the name of a config
shipped in :mod:`dfmjax.configs` (``faust_cpu``, the default; ``faust_wks``; ``faust_wks_point:3.0``;
``unsupervised``; ...). Every flag below overrides the config's value when given.

Your own unlabelled collection: a folder of meshes and nothing else (no ``train.txt``, no
``corres/``) with ``--config unsupervised``: every shape is a training shape except the ones
the config holds back for validation (``split="fit"``, :meth:`dfmjax.datasets.ShapeDataset.split`),
which the command names when it starts; without ground truth they are validated with the
label-free loss (:func:`dfmjax.evaluation.make_validation_fn`). To choose the step by that
validation, keep one checkpoint per validation (``--val_every 500 --ckpt_every 500
--keep_checkpoints <steps / 500>``): the command ends by naming the best validated step on disk
(:func:`dfmjax.train.best_validated_step`).

Re-running the same command resumes from the last checkpoint, replaying exactly the steps the
uninterrupted run would have taken (same pairs, same augmentation). A workdir that holds a run
with another config is refused. Before any pre-processing the command checks its flags, that
``--workdir`` can be written, that it holds no other run, and that ``--batch_pairs`` fits in
memory (:func:`check_batch_memory`); a run that fails before its first checkpoint removes what
it wrote, so no half-made workdir is left behind.

Several devices / several hosts (see dfmjax/distributed.py):
  On a machine with several accelerators the batch of pairs is sharded over all of them by
  default (--data_parallel; --nodata_parallel for one device). The global batch stays
  --batch_pairs (it must be divisible by the device count across processes; in one process
  the mesh shrinks to the largest divisor), parameters are replicated and the compiler
  averages the gradients, so the loss curve is the single-device one up to float
  reassociation.

  N processes (e.g. one per host), started alike with their own rank:
    dfmjax-train --config ... --workdir /shared/runs/x \
        --coordinator_address host0:12345 --num_processes N --process_id I
  (host0:12345 = an address of process 0 that every process can reach; the workdir should be
  on storage all processes see: orbax writes one checkpoint with all of them taking part;
  process 0 alone writes the history and the log.) Each process feeds only its share of every
  batch to its devices. On CPU the collectives run over gloo. To try it on one CPU machine
  with simulated devices:
    XLA_FLAGS=--xla_force_host_platform_device_count=2 NPROC=8 dfmjax-train ...
  (NPROC sizes XLA's CPU thread pool; with fewer threads than 2 x the simulated devices the
  step's collectives can deadlock.)
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import sys
from typing import Optional, Sequence, Tuple

from absl import flags

from dfmjax import cli, distributed, preflight
from dfmjax.batching import bucket
from dfmjax.checkpoint import committed_steps
from dfmjax.datasets import ShapeDataset
from dfmjax.errors import DfmError
from dfmjax.evaluation import make_validation_fn
from dfmjax.train import best_validated_step, train, workdir_state

__all__ = ["define_flags", "build_config", "pair_bytes_lower_bound", "available_memory", "check_batch_memory",
           "held_back_note", "remove_unfinished_run", "main", "run"]

FLAGS = flags.FLAGS

#: What a run writes into its workdir (removed again when it fails before its first checkpoint).
RUN_FILES = ("config.json", "history.jsonl", "checkpoints")


def define_flags() -> None:
    """Define the command's absl flags (once; called by :func:`run` and ``experiments/train.py``)."""
    if "workdir" in FLAGS:
        return
    flags.DEFINE_string("config", "faust_cpu", "Python config file defining get_config() -> TrainConfig, or the "
                        "name of a config shipped in dfmjax.configs (faust_cpu, faust_wks, faust_wks_point:3.0, "
                        "unsupervised, ...); 'file.py:arg' or 'name:arg' passes arg to get_config.")
    flags.DEFINE_string("workdir", None, "Run directory (config.json, checkpoints/, history.jsonl). Required.")
    flags.DEFINE_string("data_root", None, "Dataset root: a folder of meshes (.off/.ply/.obj), with corres/*.vts "
                        "ground truth and train.txt/test.txt splits when it has them (overrides the config).")
    flags.DEFINE_integer("steps", None, "Optimisation steps (paper: 10000).")
    flags.DEFINE_integer("batch_pairs", None, "Shape pairs per step (paper: 4).")
    flags.DEFINE_integer("seed", None, "Seed of the pair order, initialisation and augmentation.")
    flags.DEFINE_enum("backbone", None, ["kpconv", "diffusionnet"],
                      "Feature extractor (overrides the config's, with its defaults).")
    flags.DEFINE_integer("ckpt_every", 200, "Checkpoint every N steps (atomic; the last --keep_checkpoints are kept).")
    flags.DEFINE_integer("keep_checkpoints", 2, "How many of the latest checkpoint steps stay on disk: set it to "
                         "--steps / --ckpt_every to choose a step by validation afterwards, then delete the others.")
    flags.DEFINE_integer("log_every", 20, "Log step, loss, steps/s and ETA every N steps.")
    flags.DEFINE_integer("val_every", 500, "Validate every N steps (0: never) on the config's validation pairs: "
                         "ground-truth errors, or the label-free loss on shapes without ground truth.")
    flags.DEFINE_integer("stop_at", None, "Stop after this step (the schedule still targets --steps).")
    flags.DEFINE_float("watchdog", 900.0, "Exit with status 3 if no step finishes for this many seconds (0: off).")
    flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory (default $DFMJAX_CACHE or ~/.cache/dfmjax).")
    flags.DEFINE_bool("data_parallel", None, "Shard each batch of pairs over all devices (default: on when several "
                      "exist).")
    flags.DEFINE_string("coordinator_address", None, "host:port of process 0, for a multi-process run "
                        "(jax.distributed).")
    flags.DEFINE_integer("num_processes", None, "Number of processes of a multi-process run.")
    flags.DEFINE_integer("process_id", None, "This process's rank, 0..num_processes-1.")


def build_config():
    """The run's :class:`~dfmjax.train_config.TrainConfig`: ``--config`` with the flags that are set."""
    cfg = cli.load_config_file(FLAGS.config)
    over = {}
    for name in ("data_root", "steps", "batch_pairs", "seed"):
        if getattr(FLAGS, name) is not None:
            over[name] = getattr(FLAGS, name)
    if FLAGS.backbone is not None and FLAGS.backbone != cfg.model.backbone:
        over["model"] = dataclasses.replace(cfg.model, backbone=FLAGS.backbone, backbone_cfg=(("preset", "cpu"),))
    return dataclasses.replace(cfg, **over)


# ---- the batch against memory -------------------------------------------------------------
def pair_bytes_lower_bound(model, n_vertices: int) -> int:
    """Bytes that one pair of a training step holds at the least, for shapes of ``n_vertices``.

    The step gathers both shapes' records for every pair of its batch
    (:func:`dfmjax.train_step.bank_step_fn`), and a record holds, in float32 over the padded
    points ``P = bucket(n_vertices)``, at least the eigenvectors at the points ``(P, k)``, their
    pseudo-inverse ``(k, P)`` and the backbone's own eigenvectors ``(P, k_eig)``
    (:mod:`dfmjax.batching`). Activations and gradients come on top, so a batch this bound
    does not fit certainly fails.
    """
    k_eig = int(getattr(model.backbone_config(), "k_eig", 0) or 0)
    return 2 * 4 * bucket(n_vertices) * (2 * model.k + k_eig)


def available_memory() -> Tuple[int, str, int]:
    """``(bytes, what, devices)``: the memory a training step can use and over how many devices a
    batch is split: the free memory of one local accelerator (its share of the batch), or on
    CPU the host's available memory (``/proc/meminfo``'s MemAvailable), shared by every device."""
    import jax  # started here, after the flag checks (JAX's import takes seconds)

    devices = jax.local_devices()
    if devices[0].platform != "cpu":
        stats = devices[0].memory_stats() or {}
        if stats.get("bytes_limit"):
            return int(stats["bytes_limit"] - stats.get("bytes_in_use", 0)), f"{devices[0].device_kind} memory", \
                len(devices)
    try:
        with open("/proc/meminfo") as f:
            info = {ln.split(":")[0]: ln.split(":")[1] for ln in f if ":" in ln}
        return int(info["MemAvailable"].split()[0]) * 1024, "available host memory", 1
    except (OSError, KeyError, ValueError, IndexError):
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")), "available host memory", 1


def check_batch_memory(batch_pairs: int, per_pair: int, available: int, what: str, devices: int = 1) -> None:
    """Refuse ``--batch_pairs`` when its pairs' inputs alone (``per_pair`` bytes each,
    :func:`pair_bytes_lower_bound`; ``devices`` share a batch) exceed ``available`` bytes."""
    need = math.ceil(batch_pairs / max(devices, 1)) * per_pair
    if need > available:
        share = f" ({devices} devices share a batch)" if devices > 1 else ""
        raise preflight.problem("batch too large for memory", "--batch_pairs",
                                f"{batch_pairs:,} pairs a step hold at least {need / 2**30:,.1f} GiB of shape inputs "
                                f"({per_pair / 2**20:,.2f} MiB a pair before activations and gradients), more than "
                                f"the {available / 2**30:,.1f} GiB of {what}{share}; the paper uses 4 pairs a step")


def _largest_mesh(ds: ShapeDataset, names: Sequence[str]) -> str:
    """The shape of ``names`` whose mesh file is largest (a stand-in for the most vertices, so
    that one mesh is read instead of all of them)."""
    return max(names, key=lambda n: os.path.getsize(ds.mesh_path(n)))


# ---- the split ----------------------------------------------------------------------------
def held_back_note(ds: ShapeDataset, cfg, validating: bool, val_every: int) -> Optional[str]:
    """One line naming the shapes a ``split="fit"`` run holds back (the ``val`` split) and how
    they are used, or None when the training split holds back nothing."""
    if cfg.split != "fit":
        return None
    try:
        held = ds.split("val")
    except DfmError:
        return None
    labelled = all(ds.has_landmarks(n) for n in held)
    names = ", ".join(held[:12]) + (f", ... ({len(held)} in all)" if len(held) > 12 else "")
    if not validating:
        return (f"note: training on the {len(ds.split('fit'))} shapes of split 'fit'; held back, and not validated "
                f"(--val_every 0 or no validation pairs): {names}; a config with split='train' trains on them too")
    how = "their ground-truth errors" if labelled else "the label-free loss (they have no ground truth)"
    return (f"note: training on the {len(ds.split('fit'))} shapes of split 'fit'; held back for validation every "
            f"{val_every} steps with {how}: {names}")


# ---- a failed run ---------------------------------------------------------------------------
def remove_unfinished_run(workdir: str, created: bool) -> None:
    """Remove what a run that failed before its first checkpoint wrote: the workdir itself when
    the run ``created`` it, else only :data:`RUN_FILES` (a folder of the user's stays)."""
    if created:
        shutil.rmtree(workdir, ignore_errors=True)
        return
    for name in RUN_FILES:
        path = os.path.join(workdir, name)
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path, ignore_errors=True)
        elif os.path.lexists(path):
            os.unlink(path)


def _check_flags() -> None:
    for name in ("steps", "batch_pairs", "ckpt_every", "log_every", "keep_checkpoints"):
        preflight.check_int(f"--{name}", getattr(FLAGS, name), 1)
    preflight.check_int("--seed", FLAGS.seed, 0)
    preflight.check_int("--val_every", FLAGS.val_every, 0, why="0 never validates")
    preflight.check_int("--stop_at", FLAGS.stop_at, 1)
    preflight.check_float("--watchdog", FLAGS.watchdog, 0, why="0 turns it off")
    preflight.check_required(FLAGS, "workdir")
    preflight.check_output_dir(FLAGS.workdir, "--workdir")


def main(argv) -> None:
    """The command (absl ``main``; flags from :func:`define_flags`)."""
    # 1. flags and the workdir's location, before JAX starts (a second, not five)
    cli.start(argv, FLAGS.cache_dir)
    _check_flags()
    # imported here, not at the top: JAX's import takes seconds, and the flags come first
    distributed.initialize(FLAGS.coordinator_address, FLAGS.num_processes, FLAGS.process_id)  # before any JAX use
    # 2. the config, the workdir's run, the data and the batch: still before any pre-processing
    cfg = build_config()
    if not cfg.data_root:
        raise preflight.problem("missing flag", "--data_root", f"config {FLAGS.config} names no dataset root")
    workdir = FLAGS.workdir
    workdir_state(workdir, cfg)  # refuses another run's workdir (reads config.json only)
    ds = ShapeDataset(cfg.data_root)
    names = ds.split(cfg.split)
    if len(names) < 2:
        raise preflight.problem("too few shapes", "--data_root", f"{cfg.data_root}: split {cfg.split!r} holds "
                                f"{len(names)} shape(s); training needs at least two")
    per_pair = pair_bytes_lower_bound(cfg.model, ds.mesh(_largest_mesh(ds, names)).n_vertices)
    check_batch_memory(cfg.batch_pairs, per_pair, *available_memory())
    n_pairs = len(names) * (len(names) - 1)
    primary = distributed.is_primary()
    if cfg.batch_pairs > n_pairs and primary:
        print(f"warning: --batch_pairs {cfg.batch_pairs} exceeds the {n_pairs} ordered pairs of the {len(names)} "
              "training shapes: every step repeats pairs", file=sys.stderr, flush=True)
    validating = FLAGS.val_every > 0 and cfg.n_val_pairs > 0
    note = held_back_note(ds, cfg, validating, FLAGS.val_every)
    if note and primary:
        print(note, file=sys.stderr, flush=True)
    # 3. the work; a failure before the first checkpoint leaves no half-made workdir
    created = not os.path.lexists(workdir)
    try:
        val_fn = make_validation_fn(cfg, ds) if validating else None
        train(cfg, workdir, ckpt_every=FLAGS.ckpt_every, log_every=FLAGS.log_every,
              val_every=max(FLAGS.val_every, 1), stop_at=FLAGS.stop_at, watchdog_s=FLAGS.watchdog, val_fn=val_fn,
              data_parallel=FLAGS.data_parallel, keep_checkpoints=FLAGS.keep_checkpoints)
    except BaseException as e:
        if primary and not committed_steps(os.path.join(workdir, "checkpoints")):
            remove_unfinished_run(workdir, created)
        if "RESOURCE_EXHAUSTED" in str(e):
            raise DfmError(f"out of memory in the training step (--batch_pairs {cfg.batch_pairs}): use a smaller "
                           "--batch_pairs or smaller meshes") from None
        raise
    if primary:
        ckpts = os.path.join(workdir, "checkpoints")
        print(f"done: checkpoints in {ckpts}")
        best = best_validated_step(workdir, committed_steps(ckpts)) if validating else None
        if best is not None:
            print(f"best validated step on disk: {best['step']} ({best['metric']} {best['value']:.4g}): "
                  f"{os.path.join(ckpts, str(best['step']))}")


def run() -> None:
    """Entry point of the installed ``dfmjax-train`` command."""
    define_flags()
    cli.run(main)


if __name__ == "__main__":
    run()
