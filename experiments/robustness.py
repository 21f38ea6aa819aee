r"""The robustness experiment (the paper's Section 3.6): TOSCA horses and perturbed copies.

  nice -n 19 python experiments/robustness.py --workdir runs/robustness

1. Data: the 8 clean TOSCA horses (--horses) and perturbed copies of each at
   --levels of every --kinds (dfmjax.perturb: noise, shot noise, holes,
   micro-holes, local scaling, re-sampling, topological shortcut), written by
   dfmjax.perturb_dataset into <workdir>/data in the off + corres/*.vts layout
   (dropped landmarks: placeholder lines + corres/<name>.mask files).
   SHREC'10 is not reachable here; the paper's 8th class, "isometry", is
   covered by the clean horses themselves (they are poses of one horse).
2. Split (the paper's): --train_horses (4 clean horses) and their levels
   --train_levels (1-3) train; everything else is the test split.
3. Training: dfmjax.train.train with --config (DiffusionNet CPU preset, z-up
   augmentation) for --steps, in <workdir>/train (resumes). The ground-truth
   functional maps of training pairs use only the landmark rows kept on EVERY
   training shape (so that rows stay paired; holes drop rows); how many is
   written to the JSON (train_gt_rows).
4. Evaluation: from every clean test horse (source) to the other clean test
   horses ("clean") and to the perturbed test shapes ("perturbed": by default
   every perturbed shape of the test split whose base horse is not the source;
   --targets test_horses keeps only copies of the clean test horses), the
   direct and the symmetric point maps, raw and ZoomOut-refined, scored with
   exact geodesics on the target on the landmark rows real on both shapes
   (dfmjax.robustness.score_pairs), among --max_landmarks
   template rows (a fixed random subset, 300 of TOSCA's 5000 by default: an
   exact geodesic row costs ~0.07 s here, and every target shape needs its own;
   --geodesic_cutoff 0 computes exactly those rows and no local matrix). Each pair's result is appended
   to <workdir>/eval/<tag>.jsonl (tag: checkpoint step, settings and a hash of
   every library source file, dfmjax.reporting.code_key), so an interrupted
   evaluation resumes where it stopped and a changed library never reuses it.
5. Outputs: --out_json (all figures, per kind and per kind x level, wall times,
   the command), --out_md (the table beside the paper's four numbers: clean
   1.83 direct / 2.55 symmetric; perturbed 4.56 / 2.75) and --out_png (colour
   transfer from one test source to a clean horse and its perturbed copies at
   --fig_level, hole rims drawn in black; the paper's Figure 13 style).

Every run writes the outputs again from the cache; a finished run re-writes
them in seconds. The table alone is re-rendered from the committed per-pair
records (no run) by ``python benchmarks/reproduce.py --from_committed``.
The logic lives in dfmjax.robustness; this script only orchestrates it.
"""

import dataclasses
import datetime
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

HORSES = ["horse0", "horse5", "horse6", "horse7", "horse10", "horse14", "horse15", "horse17"]

FLAGS = flags.FLAGS
flags.DEFINE_string("data_root", "../shared/data/TOSCA_animals", "TOSCA_animals dataset root (read-only).")
flags.DEFINE_string("workdir", "runs/robustness", "Run directory: data/, train/, eval/.")
flags.DEFINE_string("config", os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs",
                                           "tosca_horses_cpu.py"), "Training config file.")
flags.DEFINE_list("horses", HORSES, "Clean horses to use (names in --data_root).")
flags.DEFINE_list("train_horses", HORSES[:4], "The clean horses (and their --train_levels) used for training.")
flags.DEFINE_list("kinds", None, "Perturbation kinds (default: all of dfmjax.perturb.KINDS).")
flags.DEFINE_list("levels", ["1", "2", "3", "4", "5"], "Perturbation levels to generate (1..5).")
flags.DEFINE_list("train_levels", ["1", "2", "3"], "Levels of the training horses' copies used for training.")
flags.DEFINE_integer("seed", 0, "Seed of the perturbations and of training.")
flags.DEFINE_integer("steps", 1000, "Training steps (paper: 10000; 1000 fits this CPU).")
flags.DEFINE_integer("ckpt_every", 100, "Checkpoint every N steps.")
flags.DEFINE_integer("log_every", 20, "Log every N steps.")
flags.DEFINE_float("watchdog", 900.0, "Exit with status 3 if no training step finishes for this long (0: off).")
flags.DEFINE_enum("targets", "all_test", ["all_test", "test_horses"],
                  "Perturbed targets: every perturbed shape of the test split, or only copies of the test horses.")
flags.DEFINE_bool("same_base_pairs", False, "Also match a source to perturbed copies of itself.")
flags.DEFINE_integer("max_sources", 0, "Use only the first N clean test horses as sources (0: all).")
flags.DEFINE_integer("k_refine", 100, "ZoomOut's final basis size (0: raw maps only).")
flags.DEFINE_integer("zoomout_step", 1, "ZoomOut's basis increment.")
flags.DEFINE_integer("max_landmarks", 300,
                     "Score a fixed random subset of this many template landmark rows (the same rows on every "
                     "shape and pair; an unbiased estimate of the all-row mean that bounds the exact-geodesic "
                     "cost of bad maps); 0: all rows (TOSCA: 5000).")
flags.DEFINE_enum("geodesics", "exact", ["exact", "dijkstra"], "exact (MMP) or dijkstra (APPROXIMATE, labelled).")
flags.DEFINE_float("geodesic_cutoff", 0.0,
                   "Radius (x sqrt(area)) of the per-shape local exact-geodesic matrix; 0: none, every scored "
                   "landmark gets its full exact row (cheaper for a few hundred rows on many target shapes).")
flags.DEFINE_integer("workers", 2, "Processes for exact geodesic rows.")
flags.DEFINE_integer("fig_level", 3, "Perturbation level shown in the figure.")
flags.DEFINE_string("out_json", "benchmarks/results/robustness.json", "Results JSON.")
flags.DEFINE_string("out_md", "benchmarks/results/robustness.md", "Results table (Markdown).")
flags.DEFINE_string("out_png", "benchmarks/results/robustness.png", "Colour-transfer figure.")
flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory.")


# ------------------------------------------------------------------------------------------- setup


def _check_flags():
    from dfmjax import perturb as P
    from dfmjax.errors import DfmError

    horses, train = list(FLAGS.horses), list(FLAGS.train_horses)
    if len(set(horses)) != len(horses):
        raise DfmError("--horses lists a horse twice")
    bad = [h for h in train if h not in horses]
    if bad:
        raise DfmError(f"--train_horses {', '.join(bad)} not in --horses")
    if not train or len(train) == len(horses):
        raise DfmError("--train_horses must keep at least one horse of --horses for training and one for testing")
    kinds = list(FLAGS.kinds) if FLAGS.kinds else list(P.KINDS)
    for k in kinds:
        if k not in P.KINDS:
            raise DfmError(f"--kinds: unknown perturbation {k!r}; choose from {', '.join(P.KINDS)}")

    def ints(name):
        try:
            vals = sorted({int(v) for v in getattr(FLAGS, name)})
        except ValueError:
            raise DfmError(f"--{name} must be integers in 1..5") from None
        if any(v not in P.LEVELS for v in vals):
            raise DfmError(f"--{name} must be integers in 1..5")
        return vals

    levels, train_levels = ints("levels"), ints("train_levels")
    if FLAGS.steps < 1:
        raise DfmError("--steps must be >= 1")
    return horses, train, kinds, levels, train_levels




def _train(cfg, workdir, ds):
    """Train (or resume, or skip when finished); returns (params, step, train_gt_rows, wall_s)."""
    from dfmjax.errors import DfmError
    from dfmjax.robustness import common_rows, training_bank
    from dfmjax.train import check_workdir, load_params, train

    t0 = time.time()
    check_workdir(workdir, cfg)
    step = None
    try:
        _, params, step = load_params(workdir)
    except DfmError:
        pass
    names = ds.split("train")
    rows = int(common_rows(ds, names).sum())
    if step is None or step < cfg.steps:
        bank, rows = training_bank(ds, names, cfg.model)
        print(f"[train] {len(names)} training shapes, {rows} ground-truth landmark rows kept on all of them, "
              f"{cfg.steps} steps in {workdir}", flush=True)
        train(cfg, workdir, ckpt_every=FLAGS.ckpt_every, log_every=FLAGS.log_every, watchdog_s=FLAGS.watchdog,
              bank=bank, val_fn=None)
        _, params, step = load_params(workdir)
    else:
        print(f"[train] finished run found in {workdir} (step {step})", flush=True)
    return params, step, rows, time.time() - t0



# ---------------------------------------------------------------------------------------------- main


def main(argv):
    import platform

    import numpy as np

    from dfmjax.cache import atomic_write_text, content_key
    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.errors import DfmError
    from dfmjax.inference import Matcher
    from dfmjax.perturb_dataset import parse_name, perturbed_name, read_manifest, write_perturbed_dataset
    from dfmjax.reporting import code_key
    from dfmjax.robustness import (ROBUSTNESS_PAPER, colour_transfer_figure, robustness_aggregate,
                                   robustness_markdown, robustness_pairs, score_pairs)
    from dfmjax.train import history_span_s

    cli.start(argv, FLAGS.cache_dir)
    horses, train_horses, kinds, levels, train_levels = _check_flags()
    src = ShapeDataset(FLAGS.data_root)
    for h in horses:
        src.mesh_path(h)
    t_start = time.time()
    wall = {}

    # 1. data
    workdir = os.path.abspath(FLAGS.workdir)
    print(f"[data] {len(horses)} horses x ({len(kinds)} kinds x {len(levels)} levels + clean) in {workdir}/data",
          flush=True)
    root = write_perturbed_dataset(FLAGS.data_root, os.path.join(workdir, "data"), names=horses, kinds=kinds,
                                   levels=levels, seed=FLAGS.seed, include_clean=True, train_names=train_horses,
                                   train_levels=train_levels)
    manifest = read_manifest(root)
    ds = ShapeDataset(root)
    wall["data"] = time.time() - t_start
    if manifest["rejected"]:
        print(f"[data] {len(manifest['rejected'])} perturbation(s) rejected (no valid mesh), e.g. "
              f"{manifest['rejected'][0]['base']} {manifest['rejected'][0]['kind']} "
              f"{manifest['rejected'][0]['level']}: {manifest['rejected'][0]['reason']}", flush=True)
    if len(ds.split("train")) < 2:
        raise DfmError("the training split has fewer than 2 shapes")

    # 2. training
    cfg = cli.load_config_file(FLAGS.config)
    cfg = dataclasses.replace(cfg, data_root=root, steps=FLAGS.steps, seed=FLAGS.seed, split="train")
    train_dir = os.path.join(workdir, "train")
    t0 = time.time()
    params, step, gt_rows, _ = _train(cfg, train_dir, ds)
    wall["train"] = time.time() - t0

    # 3. evaluation
    t0 = time.time()
    sources, pairs = robustness_pairs(ds, FLAGS.max_sources, FLAGS.targets, FLAGS.same_base_pairs)
    if not pairs:
        raise DfmError("no evaluation pairs: need two clean test horses, or perturbed test shapes of another "
                       "horse (or --same_base_pairs)")
    matcher = Matcher(cfg.model, params, k_refine=FLAGS.k_refine, zoomout_step=FLAGS.zoomout_step)
    tag = content_key(np.zeros(0), step=int(step), train=cfg.identity(), k_refine=FLAGS.k_refine,
                      zoomout_step=FLAGS.zoomout_step, geodesics=FLAGS.geodesics, data=manifest["params"],
                      max_landmarks=FLAGS.max_landmarks, code=code_key())[:16]
    rows = landmark_subset(len(ds.landmarks(sources[0])), FLAGS.max_landmarks, FLAGS.seed)
    cache_path = os.path.join(workdir, "eval", f"{tag}.jsonl")
    print(f"[eval] {len(pairs)} pairs from {len(sources)} source(s); per-pair cache {cache_path}", flush=True)
    recs = score_pairs(matcher, ds, pairs, cache_path, keep=set(sources), rows=rows, k_refine=FLAGS.k_refine,
                       geodesics=FLAGS.geodesics, geodesic_cutoff=FLAGS.geodesic_cutoff, workers=FLAGS.workers)
    wall["eval"] = time.time() - t0
    stages = ["raw"] + (["zoomout"] if FLAGS.k_refine > cfg.model.k else [])
    res = robustness_aggregate(recs, stages, kinds, levels)

    # 4. figure: first source, a clean horse (another test horse when there is one) and its copies
    t0 = time.time()
    fig_path = None
    if FLAGS.out_png:
        clean_targets = [t for s, t, g in pairs if s == sources[0] and g == "clean"]
        base = clean_targets[0] if clean_targets else next(parse_name(t)[0] for s, t, g in pairs if s == sources[0])
        lv = FLAGS.fig_level if FLAGS.fig_level in levels else levels[-1]
        targets = ([base] if base in ds.names else []) + [
            perturbed_name(base, k, lv) for k in kinds if perturbed_name(base, k, lv) in ds.names]
        fig_path = colour_transfer_figure(matcher, ds, sources[0], targets, FLAGS.out_png,
                                          refine=FLAGS.k_refine > cfg.model.k)
    wall["figure"] = time.time() - t0
    wall["total"] = time.time() - t_start

    shapes = {s["name"]: s for s in manifest["shapes"]}
    meta = dict(
        command=" ".join(sys.argv),
        timestamp=datetime.datetime.now().isoformat(timespec="seconds"),
        machine=f"{platform.node()} ({os.cpu_count()} CPUs, {platform.processor() or platform.machine()})",
        checkpoint=os.path.join(train_dir, "checkpoints"), checkpoint_step=int(step), steps=cfg.steps,
        batch_pairs=cfg.batch_pairs, backbone=f"{cfg.model.backbone} {dict(cfg.model.backbone_cfg)}",
        config=cfg.to_dict(), data=root, horses=horses, train_horses=train_horses, kinds=kinds, levels=levels,
        train_levels=train_levels, seed=FLAGS.seed, n_train_shapes=len(ds.split("train")),
        n_test_shapes=len(ds.split("test")), n_landmarks=len(ds.landmarks(horses[0])), train_gt_rows=gt_rows,
        sources=sources, targets=FLAGS.targets, same_base_pairs=FLAGS.same_base_pairs, geodesics=FLAGS.geodesics,
        k_refine=FLAGS.k_refine, zoomout_step=FLAGS.zoomout_step, stages=stages, eval_cache=cache_path,
        scored_rows=int(rows.sum()),
        n_rejected=len(manifest["rejected"]), rejected=manifest["rejected"],
        distortion={n: s["distortion"] for n, s in shapes.items() if s["kind"]},
        kept_landmarks={n: [s["kept_vts"], s["kept_sym"]] for n, s in shapes.items() if s["kind"]},
        wall_time_s=wall, train_history_wall_s=history_span_s(train_dir),
        eval_pair_seconds_total=float(sum(r.get("time_s", 0.0) for r in recs)), figure=fig_path,
    )
    out = dict(paper=ROBUSTNESS_PAPER, results=res, meta=meta, per_pair=recs)
    if FLAGS.out_json:
        atomic_write_text(FLAGS.out_json, json.dumps(out, indent=1))
    md = robustness_markdown(res, meta)
    if FLAGS.out_md:
        atomic_write_text(FLAGS.out_md, md)
    for g in ("clean", "perturbed"):
        r = res[g]
        best = stages[-1]
        fmt = lambda x: "n/a" if x is None else f"{x:.2f}"  # noqa: E731
        print(f"{g:9s} ({r['n_pairs']} pairs)  direct {fmt(r[best]['direct'])}  symmetric "
              f"{fmt(r[best]['symmetric'])}  [{best}]   paper: {ROBUSTNESS_PAPER[g]['direct']} / {ROBUSTNESS_PAPER[g]['symmetric']}")
    print(f"wrote {', '.join(p for p in (FLAGS.out_json, FLAGS.out_md, fig_path) if p)}  "
          f"(this run {wall['total']:.0f} s)")


if __name__ == "__main__":
    cli.run(main)
