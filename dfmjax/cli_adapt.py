r"""The adapt command: test-time adaptation of a checkpoint on a test collection (no ground truth read).

Installed as ``dfmjax-adapt`` and run by ``experiments/adapt.py`` (the same flags)::

  dfmjax-adapt --checkpoint faust_wks --data_root my_meshes/ --pairs all --out runs/adapted --steps 200
  python experiments/adapt.py --checkpoint dfmjax/pretrained/faust_wks \
      --data_root runs/stress/faust_so3 --pairs runs/stress/faust_so3/pairs.txt \
      --out runs/adapted/faust_so3 --steps 200

fine-tunes the network with the unsupervised loss of :mod:`dfmjax.unsupervised` on the shapes
that appear in ``--pairs`` (pairs drawn at random among them; ``--max_pairs`` keeps only the
first N pairs' shapes) and writes an adapted checkpoint workdir to ``--out`` (``config.json``,
``checkpoints/<steps>``, ``adapt.json`` with the source checkpoint, the settings, the shapes, the
loss curve and the wall time). ``--checkpoint`` is a training workdir, its ``checkpoints/<step>``
folder, or the name of a shipped model (:mod:`dfmjax.pretrained`). Evaluate the result like any
checkpoint (``dfmjax-match --checkpoint runs/adapted ...``, ``experiments/evaluate.py``).

Only the meshes are read: no ``corres/`` file is opened (the bank is built without ground
truth), so the collection may be unlabelled. Flags, the checkpoint and the output location are
checked before any work (one ``error:`` line, exit 2, nothing written).
"""

from __future__ import annotations

import os
import time

from absl import flags

from dfmjax import cli, preflight
from dfmjax.adapt import AdaptConfig, adapt, save_adapted
from dfmjax.batching import build_bank
from dfmjax.cli_match import resolve_checkpoint
from dfmjax.datasets import ShapeDataset
from dfmjax.unsupervised import orientation_tensor

__all__ = ["define_flags", "check_flags", "main", "run"]

FLAGS = flags.FLAGS


def define_flags() -> None:
    """Define the command's absl flags (once; called by :func:`run` and ``experiments/adapt.py``)."""
    if "max_pairs" in FLAGS:
        return
    flags.DEFINE_string("checkpoint", None, "Training workdir (latest step), its checkpoints/<step> folder, or a "
                        "shipped model's name (dfmjax.pretrained). Required.")
    flags.DEFINE_string("data_root", None, "Dataset root holding the shapes (corres/ not needed). Required.")
    flags.DEFINE_string("pairs", "test", "'test', 'train', 'all' or a pairs file: adapt on the shapes of these pairs.")
    flags.DEFINE_string("out", None, "Output workdir of the adapted checkpoint (must not hold a checkpoint). Required.")
    flags.DEFINE_integer("steps", 200, "Adaptation steps.")
    flags.DEFINE_float("lr", 1e-4, "Constant Adam learning rate.")
    flags.DEFINE_integer("batch_pairs", 1, "Pairs per step.")
    flags.DEFINE_integer("max_pairs", 0, "Use only the shapes of the first N pairs (0: all).")
    flags.DEFINE_integer("seed", 0, "Seed of the pair draws and point samples.")
    flags.DEFINE_enum("pair_groups", "any", ["any", "class"], "Pairs a step draws: any two of the shapes, or two of "
                      "one class (the name without trailing digits: cat0, cat10 -> cat), for several species.")
    flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory.")
    flags.DEFINE_bool("progress", True, "Progress bars (--noprogress for logs).")


def check_flags() -> None:
    """The flags and the output location (no file read, nothing written)."""
    preflight.check_required(FLAGS, "checkpoint", "data_root", "out")
    preflight.check_int("--steps", FLAGS.steps, 1)
    preflight.check_int("--batch_pairs", FLAGS.batch_pairs, 1)
    preflight.check_int("--max_pairs", FLAGS.max_pairs, 0, why="0 uses all pairs")
    preflight.check_int("--seed", FLAGS.seed, 0)
    if not (FLAGS.lr > 0 and FLAGS.lr < float("inf")):
        raise preflight.problem("bad flag value", "--lr", f"{FLAGS.lr}: must be a finite number > 0")
    if os.path.isdir(os.path.join(FLAGS.out, "checkpoints")):
        raise preflight.problem("output exists", FLAGS.out, "already holds a checkpoint; pass a new --out")
    preflight.check_output_dir(FLAGS.out, "--out")


def main(argv) -> None:
    """The command (absl ``main``; flags from :func:`define_flags`)."""
    cli.start(argv, FLAGS.cache_dir)
    check_flags()
    checkpoint = resolve_checkpoint(FLAGS.checkpoint)  # checked; a shipped model's name -> its folder
    ds = ShapeDataset(FLAGS.data_root)
    pairs = ds.pairs(FLAGS.pairs)
    if FLAGS.max_pairs:
        pairs = pairs[: FLAGS.max_pairs]
    names = sorted({n for p in pairs for n in p})
    if len(names) < 2:
        raise preflight.problem("too few shapes", "--pairs", f"{len(names)} shape(s) in {FLAGS.pairs!r}; "
                                "adaptation needs a pair")
    for n in names:
        ds.mesh(n)  # every mesh checked before the work
    cfg, params, step = preflight.check_checkpoint(checkpoint)
    # imported here, not at the top: JAX's import takes seconds, and the flags come first
    acfg = AdaptConfig(steps=FLAGS.steps, lr=FLAGS.lr, batch_pairs=FLAGS.batch_pairs, seed=FLAGS.seed,
                       pair_groups="" if FLAGS.pair_groups == "any" else FLAGS.pair_groups)
    t0 = time.time()
    bank = build_bank(ds, names, cfg.model, with_gt=False, orient_fn=orientation_tensor, progress=FLAGS.progress)
    params, losses, opt_state = adapt(cfg.model, params, bank, acfg, progress=FLAGS.progress, return_state=True)
    wall = time.time() - t0
    save_adapted(FLAGS.out, cfg.model, params, opt_state, acfg, checkpoint, FLAGS.data_root, names, losses, wall)
    print(f"adapted {FLAGS.checkpoint} (step {step}) on {len(names)} shapes for {FLAGS.steps} steps in {wall:.0f} s: "
          f"loss {losses[0]:.4f} -> {losses[-1]:.4f}; wrote {FLAGS.out}")


def run() -> None:
    """Entry point of the installed ``dfmjax-adapt`` command."""
    define_flags()
    cli.run(main)


if __name__ == "__main__":
    run()
