r"""Evaluate a checkpoint on a dataset: direct, symmetric and self-symmetry errors.

Usage:
  python experiments/evaluate.py --checkpoint benchmarks/checkpoints/faust \
      --data_root ../shared/data/FAUST_r --pairs test --out results/faust_test.json \
      [--save_maps results/maps]

Writes the JSON (keys ``raw`` and ``zoomout``, each with mean ``direct``,
``symmetric``, ``self_symmetry`` errors x100 and ``per_pair`` values, plus
``n_pairs``, ``checkpoint``, ``data_root``, ``geodesics``) and cumulative
error-curve PNGs beside it (``<out stem>.<kind>.png``). Every input is checked
before anything is written, so bad input leaves no partial output.

Several devices / several hosts (see dfmjax/distributed.py): the pairs are matched
on all local devices concurrently by default (--data_parallel; --nodata_parallel
for one). With N processes, started alike with their own rank,
    python experiments/evaluate.py --checkpoint ... --data_root ... --out ... \
        --coordinator_address host0:12345 --num_processes N --process_id I
each process scores the pairs whose target shape it owns (so it computes only
those shapes' geodesics) and process 0 gathers everything and alone writes the
JSON, the curves and --save_maps. The output is the single-process one, bit for
bit (only wall_time_s differs).
"""

import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Training workdir (latest step) or its checkpoints/<step> folder. Required.")
flags.DEFINE_string("data_root", None, "Dataset root in the off + corres/*.vts layout. Required.")
flags.DEFINE_string("pairs", "test", "'test', 'train', 'all' (all ordered pairs of that split) or a pairs file.")
flags.DEFINE_string("out", None, "Output JSON path. Required.")
flags.DEFINE_string("save_maps", None, "Folder for the point maps (refined; unrefined under raw/).")
flags.DEFINE_enum("geodesics", "exact", ["exact", "dijkstra"], "exact (MMP) or dijkstra (APPROXIMATE, labelled).")
flags.DEFINE_integer("k_refine", 100, "ZoomOut's final basis size (0: no refinement).")
flags.DEFINE_integer("zoomout_step", 1, "ZoomOut's basis increment.")
flags.DEFINE_integer("max_pairs", 0, "Evaluate only the first N pairs (0: all).")
flags.DEFINE_integer("workers", 1, "Processes for exact geodesic rows.")
flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory.")
flags.DEFINE_bool("data_parallel", None, "Match pairs on all local devices (default: on when several exist).")
flags.DEFINE_string("coordinator_address", None, "host:port of process 0, for a multi-process run (jax.distributed).")
flags.DEFINE_integer("num_processes", None, "Number of processes of a multi-process run.")
flags.DEFINE_integer("process_id", None, "This process's rank, 0..num_processes-1.")
flags.DEFINE_bool("progress", True, "Progress bars (--noprogress for logs).")


def preflight(ds, pairs):
    """Load every mesh and ground-truth file once, so that errors surface before any output."""
    for n in sorted({n for p in pairs for n in p}):
        ds.mesh(n)
        ds.landmarks(n)
        ds.sym_landmarks(n)


def write_outputs(res, out, title):
    from dfmjax.cache import atomic_write_text
    from dfmjax.viz import plot_cumulative_curves

    lm = res.pop("_landmark_errors")
    stem = os.path.splitext(out)[0]
    pngs = []
    for kind in ("direct", "symmetric", "self_symmetry"):
        curves = {f"{stage}": lm[stage][kind] for stage in lm if len(lm[stage][kind])}
        if curves:
            pngs.append(plot_cumulative_curves(curves, f"{stem}.{kind}.png", title=f"{title}: {kind}"))
    res["curves"] = pngs
    atomic_write_text(out, json.dumps(res, indent=1))
    return pngs


def main(argv):
    from dfmjax import distributed

    distributed.initialize(FLAGS.coordinator_address, FLAGS.num_processes, FLAGS.process_id)  # before any JAX use
    import jax

    from dfmjax.datasets import ShapeDataset
    from dfmjax.errors import DfmError
    from dfmjax.evaluation import evaluate
    from dfmjax.inference import Matcher

    cli.start(argv, FLAGS.cache_dir)
    for f in ("checkpoint", "data_root", "out"):
        if not getattr(FLAGS, f):
            raise DfmError(f"--{f} is required")
    ds = ShapeDataset(FLAGS.data_root)
    pairs = ds.pairs(FLAGS.pairs)
    if FLAGS.max_pairs:
        pairs = pairs[: FLAGS.max_pairs]
    preflight(ds, pairs)
    matcher = Matcher.from_checkpoint(FLAGS.checkpoint, k_refine=FLAGS.k_refine, zoomout_step=FLAGS.zoomout_step)
    dp = FLAGS.data_parallel if FLAGS.data_parallel is not None else jax.local_device_count() > 1
    res = evaluate(matcher, ds, pairs, geodesics=FLAGS.geodesics, refine=FLAGS.k_refine > 0,
                   save_maps=FLAGS.save_maps, workers=FLAGS.workers, devices=jax.local_devices() if dp else None,
                   shard_processes=distributed.is_multiprocess(), progress=FLAGS.progress and distributed.is_primary())
    if not distributed.is_primary():
        return
    res["checkpoint"] = os.path.abspath(FLAGS.checkpoint)
    res["data_root"] = os.path.abspath(FLAGS.data_root)
    res["pairs"] = FLAGS.pairs
    res["command"] = " ".join(sys.argv)
    pngs = write_outputs(res, FLAGS.out, os.path.basename(ds.root))
    for stage in ("raw", "zoomout"):
        if stage in res:
            r = res[stage]
            fmt = lambda v: "n/a" if v is None else f"{v:.2f}"
            print(f"{stage:8s} direct {fmt(r['direct'])}  symmetric {fmt(r['symmetric'])}  "
                  f"self-symmetry {fmt(r['self_symmetry'])}  (x100, {res['geodesics']} geodesics, {res['n_pairs']} pairs)")
    print(f"wrote {FLAGS.out} and {', '.join(pngs)}")


if __name__ == "__main__":
    cli.run(main)
