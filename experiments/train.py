r"""Train the dual Siamese deep functional map.

Usage:
  python experiments/train.py --config experiments/configs/faust_cpu.py --workdir runs/faust_cpu

Re-running the same command resumes from the last checkpoint, replaying exactly
the steps the uninterrupted run would have taken (same pairs, same
augmentation). A workdir that holds a run with another config is refused.

Every flag below overrides the config file's value when given.

Several devices / several hosts (see dfmjax/distributed.py):
  On a machine with several accelerators the batch of pairs is sharded over all of
  them by default (--data_parallel; --nodata_parallel for one device). The global
  batch stays --batch_pairs (it must be divisible by the device count across
  processes; in one process the mesh shrinks to the largest divisor), parameters
  are replicated and the compiler averages the gradients, so the loss curve is the
  single-device one up to float reassociation.

  N processes (e.g. one per host), started alike with their own rank:
    python experiments/train.py --config ... --workdir /shared/runs/x \
        --coordinator_address host0:12345 --num_processes N --process_id I
  (host0:12345 = an address of process 0 that every process can reach; the workdir
  should be on storage all processes see: orbax writes one checkpoint with all of
  them taking part; process 0 alone writes the history and the log.) Each process
  feeds only its share of every batch to its devices. On CPU the
  collectives run over gloo. To try it on one CPU machine with simulated devices:
    XLA_FLAGS=--xla_force_host_platform_device_count=2 NPROC=8 python experiments/train.py ...
  (NPROC sizes XLA's CPU thread pool; with fewer threads than 2 x the simulated
  devices the step's collectives can deadlock.)
"""

import dataclasses
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("config", "experiments/configs/faust_cpu.py", "Python config file defining get_config() -> TrainConfig.")
flags.DEFINE_string("workdir", None, "Run directory (config.json, checkpoints/, history.jsonl). Required.")
flags.DEFINE_string("data_root", None, "Dataset root in the off + corres/*.vts layout (overrides the config).")
flags.DEFINE_integer("steps", None, "Optimisation steps (paper: 10000).")
flags.DEFINE_integer("batch_pairs", None, "Shape pairs per step (paper: 4).")
flags.DEFINE_integer("seed", None, "Seed of the pair order, initialisation and augmentation.")
flags.DEFINE_enum("backbone", None, ["kpconv", "diffusionnet"], "Feature extractor (overrides the config's, with its defaults).")
flags.DEFINE_integer("ckpt_every", 200, "Checkpoint every N steps (atomic; the last 2 are kept).")
flags.DEFINE_integer("log_every", 20, "Log step, loss, steps/s and ETA every N steps.")
flags.DEFINE_integer("val_every", 500, "Score a few training-split pairs every N steps (0: never).")
flags.DEFINE_integer("stop_at", None, "Stop after this step (the schedule still targets --steps).")
flags.DEFINE_float("watchdog", 900.0, "Exit with status 3 if no step finishes for this many seconds (0: off).")
flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory (default $DFMJAX_CACHE or ~/.cache/dfmjax).")
flags.DEFINE_bool("data_parallel", None, "Shard each batch of pairs over all devices (default: on when several exist).")
flags.DEFINE_string("coordinator_address", None, "host:port of process 0, for a multi-process run (jax.distributed).")
flags.DEFINE_integer("num_processes", None, "Number of processes of a multi-process run.")
flags.DEFINE_integer("process_id", None, "This process's rank, 0..num_processes-1.")


def build_config():
    from dfmjax.model import ModelConfig

    cfg = cli.load_config_file(FLAGS.config)
    over = {}
    for name in ("data_root", "steps", "batch_pairs", "seed"):
        if getattr(FLAGS, name) is not None:
            over[name] = getattr(FLAGS, name)
    if FLAGS.backbone is not None and FLAGS.backbone != cfg.model.backbone:
        over["model"] = dataclasses.replace(cfg.model, backbone=FLAGS.backbone, backbone_cfg=(("preset", "cpu"),))
    return dataclasses.replace(cfg, **over)


def main(argv):
    from dfmjax import preflight

    # the flags first, before JAX starts (a second, not five)
    for name in ("steps", "batch_pairs", "ckpt_every", "log_every"):
        preflight.check_int(f"--{name}", getattr(FLAGS, name), 1)
    preflight.check_int("--seed", FLAGS.seed, 0)
    from dfmjax import distributed

    distributed.initialize(FLAGS.coordinator_address, FLAGS.num_processes, FLAGS.process_id)  # before any JAX use
    from dfmjax.datasets import ShapeDataset
    from dfmjax.errors import DfmError
    from dfmjax.evaluation import make_validation_fn
    from dfmjax.train import train

    cli.start(argv, FLAGS.cache_dir)
    if not FLAGS.workdir:
        raise DfmError("--workdir is required")
    cfg = build_config()
    ds = ShapeDataset(cfg.data_root)
    val_fn = make_validation_fn(cfg, ds) if FLAGS.val_every > 0 and cfg.n_val_pairs > 0 else None
    train(
        cfg,
        FLAGS.workdir,
        ckpt_every=FLAGS.ckpt_every,
        log_every=FLAGS.log_every,
        val_every=max(FLAGS.val_every, 1),
        stop_at=FLAGS.stop_at,
        watchdog_s=FLAGS.watchdog,
        val_fn=val_fn,
        data_parallel=FLAGS.data_parallel,
    )
    if distributed.is_primary():
        print(f"done: checkpoints in {os.path.join(FLAGS.workdir, 'checkpoints')}")


if __name__ == "__main__":
    cli.run(main)
