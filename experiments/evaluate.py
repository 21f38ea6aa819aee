r"""Evaluate a checkpoint on a dataset: direct, symmetric and self-symmetry errors.

Usage:
  python experiments/evaluate.py --checkpoint benchmarks/checkpoints/faust \
      --data_root ../shared/data/FAUST_r --pairs test --out results/faust_test.json \
      [--save_maps results/maps]

Writes the JSON (keys ``raw``, ``zoomout`` and, with --readout_feature_weight,
``readout``, each with mean ``direct``, ``symmetric``, ``self_symmetry`` errors x100
and ``per_pair`` values, plus ``n_pairs``, ``checkpoint``, ``data_root``, ``geodesics``) and cumulative
error-curve PNGs beside it (``<out stem>.<kind>.png``). Every input (flags, output
locations, every mesh and ground-truth file, the checkpoint and its fit to its
config, vertex counts against the basis sizes) is checked before any work, so bad
input is one ``error:`` line, exit status 2, and nothing written; if writing the
outputs fails, the files this run wrote are removed again.

Resuming: every scored pair is recorded in ``<out>.partial/`` as it finishes; a rerun
of the same command after an interruption (Ctrl-C, a kill, a crash) scores only the
pairs still missing, and the folder goes once the JSON is written.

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

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli, cli_refine

FLAGS = flags.FLAGS
cli_refine.define_flags()
flags.DEFINE_string("checkpoint", None, "Training workdir (latest step) or its checkpoints/<step> folder. Required.")
flags.DEFINE_string("data_root", None, "Dataset root in the off + corres/*.vts layout. Required.")
flags.DEFINE_string("pairs", "test", "'test', 'train', 'all' (all ordered pairs of that split), 'test_self' (each "
                    "test shape with itself: the 400-pair convention's extra 20 on FAUST_r) or a pairs file.")
flags.DEFINE_string("out", None, "Output JSON path. Required.")
flags.DEFINE_string("save_maps", None, "Folder for the point maps (refined; unrefined under raw/).")
flags.DEFINE_enum("geodesics", "exact", ["exact", "dijkstra"], "exact (MMP) or dijkstra (APPROXIMATE, labelled).")
flags.DEFINE_float("readout_feature_weight", 0.0, "Also score the feature read-out (stage 'readout'): each raw "
                   "functional map's nearest-neighbour read-out at the network's k with the per-vertex features "
                   "beside it at this weight, no refinement (Matcher(readout_feature_weight=...)); 0: off.")
flags.DEFINE_integer("max_pairs", 0, "Evaluate only the first N pairs (0: all).")
flags.DEFINE_integer("n_landmarks", 0, "Score only this many fixed template rows (dfmjax.datasets.landmark_subset, "
                     "seed 0) on truncated exact geodesic rows, the setting of training's validation: cheap, "
                     "for model selection on a validation split (0: every row, full geodesics; the protocol).")
flags.DEFINE_integer("workers", 1, "Processes for exact geodesic rows.")
flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory.")
flags.DEFINE_bool("data_parallel", None, "Match pairs on all local devices (default: on when several exist).")
flags.DEFINE_string("coordinator_address", None, "host:port of process 0, for a multi-process run (jax.distributed).")
flags.DEFINE_integer("num_processes", None, "Number of processes of a multi-process run.")
flags.DEFINE_integer("process_id", None, "This process's rank, 0..num_processes-1.")
flags.DEFINE_bool("progress", True, "Progress bars (--noprogress for logs).")


def check_dataset(ds, pairs):
    """Load every mesh and ground-truth file once, so that errors surface before any output."""
    for n in sorted({n for p in pairs for n in p}):
        ds.mesh(n)
        ds.landmarks(n)
        ds.sym_landmarks(n)
        ds.landmark_mask(n)
        ds.landmark_mask(n, sym=True)


def check_flags():
    """Flags and output locations (cheap; nothing is read or written). Returns the
    ``--pair_consensus`` kinds as :class:`dfmjax.refine.RefineConfig` takes them."""
    from dfmjax import preflight

    preflight.check_required(FLAGS, "checkpoint", "data_root", "out")
    kw = cli_refine.checked_kwargs(FLAGS, FLAGS.checkpoint)
    preflight.check_float("--readout_feature_weight", FLAGS.readout_feature_weight, 0, why="0 turns it off")
    preflight.check_int("--max_pairs", FLAGS.max_pairs, 0, why="0 evaluates all pairs")
    preflight.check_int("--n_landmarks", FLAGS.n_landmarks, 0, why="0 scores every row")
    preflight.check_int("--workers", FLAGS.workers, 1)
    preflight.check_output_file(FLAGS.out, "--out")
    from dfmjax.evaluation import curve_paths

    for png in curve_paths(FLAGS.out).values():
        preflight.check_output_file(png, "--out")
    preflight.check_output_dir(FLAGS.out + ".partial", "--out")
    if FLAGS.save_maps:
        preflight.check_output_dir(FLAGS.save_maps, "--save_maps")
        for sub in ("raw",) + (("readout",) if FLAGS.readout_feature_weight else ()):
            preflight.check_output_dir(os.path.join(FLAGS.save_maps, sub), "--save_maps")
    return kw


def main(argv):
    from dfmjax import preflight

    cli.start(argv, FLAGS.cache_dir)
    # before JAX starts: flags, output locations, the checkpoint's files, the dataset
    kw = check_flags()
    from dfmjax.cli_match import resolve_checkpoint

    checkpoint = resolve_checkpoint(FLAGS.checkpoint)  # a shipped model's name -> its folder (checked)
    from dfmjax.datasets import ShapeDataset

    ds = ShapeDataset(FLAGS.data_root)
    pairs = ds.pairs(FLAGS.pairs)
    if not pairs:  # a split of fewer than two shapes (a pairs file without pairs is refused when read)
        raise preflight.problem("no pairs to evaluate", "--pairs", f"split {FLAGS.pairs!r} of {ds.root} has "
                                f"{len(ds.split(FLAGS.pairs))} shape(s); a pair needs two")
    if FLAGS.max_pairs:
        pairs = pairs[: FLAGS.max_pairs]
    check_dataset(ds, pairs)
    from dfmjax import distributed

    distributed.initialize(FLAGS.coordinator_address, FLAGS.num_processes, FLAGS.process_id)  # before any JAX use
    import jax

    from dfmjax.evaluation import evaluate, write_results
    from dfmjax.inference import Matcher
    from dfmjax.records import PairRecords

    cfg = preflight.checkpoint_config(checkpoint)  # the config alone: the size checks first
    k = cfg.model.k
    rc = kw.get("refinement")
    k_refine, step = (rc.k_end, rc.step) if rc is not None else (0, 1)
    preflight.check_refinement(k_refine, k, step, "--refine_step")
    need, reason = preflight.basis_need(cfg.model, k_refine)
    names = sorted({n for p in pairs for n in p})
    preflight.check_vertex_counts([(ds.mesh_path(n), ds.mesh(n).n_vertices) for n in names], need, reason,
                                  hint="use finer meshes" + (" or a smaller --k_refine" if k_refine else ""))
    cfg, params, ckpt_step = preflight.check_checkpoint(checkpoint)
    if k_refine and distributed.is_primary():
        n_of = {n: ds.mesh(n).n_vertices for n in names}
        a, b = max(pairs, key=lambda p: n_of[p[0]] * n_of[p[1]])
        slow = preflight.slow_zoomout_warning([(n_of[a], n_of[b])] * 2, k, k_refine, step,
                                              f"the largest pair, {a} ({n_of[a]:,} vertices) and {b} "
                                              f"({n_of[b]:,} vertices), alone")
        if slow:
            print(f"warning: {slow}", file=sys.stderr, flush=True)

    matcher = Matcher(cfg.model, params, readout_feature_weight=FLAGS.readout_feature_weight, **kw)
    print(f"{FLAGS.checkpoint}: {cli_refine.describe(kw)}", file=sys.stderr, flush=True)
    dp = FLAGS.data_parallel if FLAGS.data_parallel is not None else jax.local_device_count() > 1
    records = FLAGS.out + ".partial"  # per-pair records: a rerun after an interruption resumes from them
    written = []
    rows = None
    if FLAGS.n_landmarks:
        from dfmjax.datasets import landmark_subset

        rows = landmark_subset(len(ds.landmarks(names[0])), FLAGS.n_landmarks, seed=0)
    res = evaluate(matcher, ds, pairs, geodesics=FLAGS.geodesics, refine=k_refine > 0,
                   save_maps=FLAGS.save_maps, workers=FLAGS.workers, devices=jax.local_devices() if dp else None,
                   shard_processes=distributed.is_multiprocess(), progress=FLAGS.progress and distributed.is_primary(),
                   records_dir=records, written=written, landmark_rows=rows,
                   geodesic_cutoff=0.0 if FLAGS.n_landmarks else None)
    if not distributed.is_primary():
        return
    res["checkpoint"] = FLAGS.checkpoint if cli_refine.registered_name(FLAGS.checkpoint) else os.path.abspath(checkpoint)
    res["checkpoint_step"] = ckpt_step
    res["data_root"] = os.path.abspath(FLAGS.data_root)
    res["pairs"] = FLAGS.pairs
    res["n_landmarks"] = FLAGS.n_landmarks or None  # None: every template row
    res["command"] = " ".join(sys.argv)
    res["refinement"] = matcher.refinement.record() if k_refine else None  # the zoomout stage's settings
    res["candidates"] = matcher.candidates.record() if matcher.candidates is not None else None
    pngs = write_results(res, FLAGS.out, os.path.basename(ds.root), written)
    PairRecords(records, "").remove()
    for stage in ("raw", "readout", "zoomout"):
        if stage in res:
            r = res[stage]
            fmt = lambda v: "n/a" if v is None else f"{v:.2f}"
            print(f"{stage:8s} direct {fmt(r['direct'])}  symmetric {fmt(r['symmetric'])}  "
                  f"self-symmetry {fmt(r['self_symmetry'])}  (x100, {res['geodesics']} geodesics, {res['n_pairs']} pairs)")
    print(f"wrote {FLAGS.out} and {', '.join(pngs)}")


if __name__ == "__main__":
    cli.run(main)
