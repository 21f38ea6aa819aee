r"""Score every candidate map of a development split that holds out poses or species (per-pair records).

  python experiments/unseen_poses.py --checkpoint benchmarks/runs/faust_unseen_poses \
      --data_root runs/faust_unseen_poses --part val --out benchmarks/results/unseen_poses/faust_val.jsonl

For each pair (and each shape, for its self-symmetry) the matcher refines the network's maps and
the axiomatic ones (:mod:`dfmjax.candidates`); one JSON line per pair/shape records, for every
candidate, the error of each scored map (x100, exact geodesics; ``--n_landmarks`` scores a fixed
subset of template rows, the cheap setting for validation) and every label-free energy, so that
any selection rule and the confidence are evaluated from the records alone
(``benchmarks/report_unseen_poses.py``). Lines already in ``--out`` are kept: a rerun resumes.

Pairs: FAUST_r roots (names ``tr_reg_<subject><pose>``) are grouped by pose novelty
(:func:`dfmjax.splits.pose_pairs`: ``unseen`` both shapes in a pose never trained on, ``cross``
one of each, ``seen``); ``--max_per_group`` thins each group evenly. Other roots score their
``test_pairs.txt`` (group ``listed``).
"""

import dataclasses
import itertools
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Training workdir or checkpoints/<step>. Required.")
flags.DEFINE_string("data_root", None, "Dataset root (a subset carved by make_subset.py). Required.")
flags.DEFINE_enum("part", "val", ["val", "test"], "Which shapes: the model-selection split or the test split.")
flags.DEFINE_string("out", None, "Records file (JSON lines; resumed). Required.")
flags.DEFINE_integer("max_per_group", 30, "At most this many pairs of each pose group but 'unseen' (0: all).")
flags.DEFINE_integer("max_unseen", 0, "At most this many pairs among the unseen-pose shapes (0: all of them).")
flags.DEFINE_integer("max_self", 0, "At most this many self-symmetries: every unseen-pose shape, then seen-pose ones "
                     "evenly (0: every shape).")
flags.DEFINE_integer("n_landmarks", 0, "Score this many fixed template rows (0: every row, the protocol).")
flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory.")
flags.DEFINE_enum("lever", None, ["tta", "collection"], "Also score the network after a test-time adaptation with the "
                  "unsupervised loss (candidate 'network_<lever>'): 'tta' adapts on each pair alone (a self-symmetry "
                  "on its shape; weights restored between pairs), 'collection' once on every shape of --part. The "
                  "other candidates are copied from --base (the same jobs' records without a lever).")
flags.DEFINE_string("base", None, "With --lever: the records of the same checkpoint and jobs without it.")
flags.DEFINE_integer("refine_samples", 0, "Iterate the guided refinement on this many farthest-point samples per shape "
                     "(RefineConfig.n_samples; 0: every vertex, the guided preset's).")
flags.DEFINE_integer("adapt_steps", 20, "With --lever: adaptation steps.")
flags.DEFINE_float("adapt_lr", 1e-3, "With --lever: the adaptation's constant Adam learning rate.")


def jobs_of(ds, part):
    """``[(group, a, b)]``: the scored pairs, then ``("self", n, n)`` for every shape."""
    from dfmjax.splits import pose_pairs, thin

    names = ds.split(part)
    listed = os.path.join(ds.root, "test_pairs.txt")
    try:
        groups = pose_pairs(names)
    except ValueError:  # not FAUST_r names: the root's listed pairs
        from dfmjax.datasets import read_pairs

        groups = {"listed": [p for p in read_pairs(listed) if p[0] in names and p[1] in names]}
    cap = {"unseen": FLAGS.max_unseen}
    lists = [[(g, a, b) for a, b in thin(ps, cap.get(g, FLAGS.max_per_group))] for g, ps in groups.items()]
    selfs = names
    if FLAGS.max_self and "listed" not in groups:
        from dfmjax.splits import UNSEEN_POSES, faust_pose

        unseen = [n for n in names if faust_pose(n) in UNSEEN_POSES]
        seen = [n for n in names if n not in unseen]
        selfs = sorted(unseen + thin(seen, max(FLAGS.max_self - len(unseen), 0)))
    lists.append([("self", n, n) for n in selfs])
    # round robin over the groups, so that a run stopped early still holds every group
    return [j for rnd in itertools.zip_longest(*lists) for j in rnd if j is not None]


def scored_maps(group):
    """``((kind, point map), ...)`` scored for a job of ``group``."""
    return (("self_symmetry", "self_a"),) if group == "self" else (("direct", "direct_ab"), ("symmetric", "symmetric_ab"))


def lever_records(matcher, ds, todo, prep, geo_of, rows):
    """``--lever``: each base record plus the adapted network's refined maps (candidate
    ``network_<lever>``: errors, energies, adaptation and match seconds)."""
    from tqdm import tqdm

    from dfmjax.adapt import AdaptConfig
    from dfmjax.metrics import landmark_errors

    with open(FLAGS.base) as f:
        base = {(r["source"], r["target"]): r for r in map(json.loads, f)}
    missing = [(a, b) for _, a, b in todo if (a, b) not in base]
    if missing:  # the lever is compared on the base's jobs only
        print(f"note: --base {FLAGS.base} lacks {len(missing)} of the jobs (first {missing[0]}); they are skipped",
              file=sys.stderr)
        todo = [j for j in todo if (j[1], j[2]) in base]
    acfg = AdaptConfig(steps=FLAGS.adapt_steps, lr=FLAGS.adapt_lr)
    name = f"network_{FLAGS.lever}"
    solo = dataclasses.replace(matcher.candidates, axiomatic=())  # the adapted network's maps and energies only
    collection = None
    if FLAGS.lever == "collection":
        t0 = time.time()
        collection = matcher.adapted([ds.mesh(n) for n in ds.split(FLAGS.part)], acfg, progress=True)
        collection.candidates = solo
        collection_s = time.time() - t0
    for group, a, b in tqdm(todo, desc=f"pairs ({name})", file=sys.stderr):
        rec = json.loads(json.dumps(base[(a, b)]))
        t0 = time.time()
        if collection is None:
            adapted = matcher.adapted([ds.mesh(a), ds.mesh(b)], acfg)
            adapted.candidates = solo
            rec["adapt_s"] = time.time() - t0
        else:
            adapted, rec["adapt_s"] = collection, collection_s
        scored = scored_maps(group)
        t1 = time.time()
        r = adapted.match_prepared(prep(a), prep(b), which=tuple(w for _, w in scored))
        rec["adapted_match_s"] = time.time() - t1
        rec["lever"] = {"name": FLAGS.lever, "steps": acfg.steps, "lr": acfg.lr}
        rec["energies"][name] = r.energies["network"]
        for kind, w in scored:
            gt = ds.ground_truth(a, b, kind, rows=rows)
            rec["errors"][kind][name] = float(100 * landmark_errors(r.refined[w], gt, geo_of(b)).mean())
        with open(FLAGS.out, "a") as f:
            f.write(json.dumps(rec) + "\n")
    print(f"{len(todo)} records added to {FLAGS.out}")


def main(argv):
    cli.start(argv, FLAGS.cache_dir)
    from dfmjax import preflight

    preflight.check_required(FLAGS, "checkpoint", "data_root", "out")
    if FLAGS.lever:
        preflight.check_required(FLAGS, "base")
        if not os.path.isfile(FLAGS.base):
            raise preflight.problem("no such records file", "--base", FLAGS.base)
    import numpy as np
    from tqdm import tqdm

    from dfmjax.candidates import CandidateConfig
    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.inference import Matcher
    from dfmjax.metrics import landmark_errors

    ds = ShapeDataset(FLAGS.data_root)
    jobs = jobs_of(ds, FLAGS.part)
    done = set()
    if os.path.isfile(FLAGS.out):
        with open(FLAGS.out) as f:
            done = {(r["source"], r["target"]) for r in map(json.loads, f)}
    os.makedirs(os.path.dirname(os.path.abspath(FLAGS.out)), exist_ok=True)
    # the default path of the shipped model (dfmjax.pretrained.matcher_defaults("faust")) on this checkpoint
    refinement = dataclasses.replace(Matcher.GUIDED, n_samples=FLAGS.refine_samples)
    matcher = Matcher.from_checkpoint(FLAGS.checkpoint, refinement=refinement, candidates=CandidateConfig())
    rows = None
    if FLAGS.n_landmarks:
        rows = landmark_subset(len(ds.landmarks(ds.split(FLAGS.part)[0])), FLAGS.n_landmarks, seed=0)
    prepared, geo = {}, {}

    def prep(n):
        if n not in prepared:
            prepared[n] = matcher.prepare(ds.mesh(n))
        return prepared[n]

    def geo_of(n):
        if n not in geo:
            geo[n] = GeodesicDistances(ds.mesh(n), mode="exact", **({"cutoff": 0.0} if rows is not None else {}))
        return geo[n]

    todo = [j for j in jobs if (j[1], j[2]) not in done]
    if FLAGS.lever:
        return lever_records(matcher, ds, todo, prep, geo_of, rows)
    for group, a, b in tqdm(todo, desc="pairs", file=sys.stderr):
        t0 = time.time()
        scored = scored_maps(group)
        r = matcher.match_prepared(prep(a), prep(b), which=tuple(w for _, w in scored))
        t1 = time.time()
        rec = {"group": group, "source": a, "target": b, "checkpoint": FLAGS.checkpoint, "n_landmarks": FLAGS.n_landmarks,
               "match_s": t1 - t0, "errors": {}, "chosen": r.chosen,
               "confidence": r.confidence, "energies": r.energies}
        for kind, w in scored:
            gt = ds.ground_truth(a, b, kind, rows=rows)
            errs = {"network_raw": r.raw[w]}
            errs.update(r.candidates)
            rec["errors"][kind] = {c: float(100 * landmark_errors(m if c == "network_raw" else m[w], gt,
                                                                  geo_of(b)).mean()) for c, m in errs.items()}
        rec["score_s"] = time.time() - t1
        with open(FLAGS.out, "a") as f:
            f.write(json.dumps(rec) + "\n")
    print(f"{len(jobs)} records in {FLAGS.out}")


if __name__ == "__main__":
    cli.run(main)
