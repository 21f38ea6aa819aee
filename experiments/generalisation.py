r"""The generalisation table (issue 18): models x (FAUST_r test, stress sets, horse15).

  python experiments/make_stress_sets.py --data_root ../shared/data/FAUST_r --out runs/stress --seed 0
  python experiments/make_subset.py --data_root ../shared/data/TOSCA_animals \
      --train horse0,horse5,horse6,horse7 --test horse10,horse14,horse15,horse17 --out runs/horses_clean
  python experiments/generalisation.py \
      --models xyz_shipped=benchmarks/checkpoints/faust,wks=dfmjax/pretrained/faust_wks \
      --horse_models xyz_shipped=benchmarks/results/robustness.json,wks=benchmarks/runs/tosca_horses_wks

For every model and set (dfmjax.generalisation) it scores the set's pairs (``--subset
cycle``: 20 paired pairs per FAUST_r set, 2 horse pairs; ``all``: every pair) raw and
after ZoomOut, on a fixed subset of ``--n_landmarks`` template rows with exact (MMP)
geodesics, and writes the per-pair records to ``<--records>/<model>/<set>.json``, then
the table ``<--out>.json`` / ``<--out>.md``. A record is reused only when it was made by
the same library code (dfmjax.reporting.code_key), checkpoint step and settings, so a
rerun after an interruption or with more models only computes what is missing (and an
interrupted set resumes from its ``.partial`` folder). ``--horse_models`` may name a
committed robustness JSON (its clean pairs into horse15) for a model whose horse
checkpoint is not committed. Re-render the table alone from the records:
``python experiments/generalisation.py --render_only``.
"""

import dataclasses
import datetime
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli, cli_refine

FLAGS = flags.FLAGS
cli_refine.define_flags()  # --refinement, --k_refine, --feature_weight, ...: the flags every script shares
flags.DEFINE_list("models", ["xyz_shipped=benchmarks/checkpoints/faust"], "name=checkpoint of FAUST_r models.")
flags.DEFINE_list("horse_models", [], "name=checkpoint (or a robustness JSON) of horse models, per row name.")
flags.DEFINE_list("sets", ["faust_test", "faust_so3", "faust_rigid_scale", "faust_flipped", "faust_resampled",
                           "horse15"], "Sets to score.")
flags.DEFINE_string("faust_root", "../shared/data/FAUST_r", "FAUST_r root.")
flags.DEFINE_string("stress_root", "runs/stress", "Output folder of experiments/make_stress_sets.py.")
flags.DEFINE_string("horse_root", "runs/horses_clean", "Output folder of experiments/make_subset.py (horses).")
flags.DEFINE_enum("subset", "cycle", ["cycle", "all"], "Pairs per set (dfmjax.generalisation).")
flags.DEFINE_integer("n_landmarks", 500, "Template rows scored (a fixed random subset; 0: all).")
flags.DEFINE_string("records", "benchmarks/results/generalisation", "Folder of the per-model, per-set records.")
flags.DEFINE_string("out", "benchmarks/results/generalisation", "Output stem of the table (.json, .md).")
flags.DEFINE_string("shipped", "", "Row name of the model shipped as the default checkpoint.")
flags.DEFINE_string("shipped_checkpoint", "", "Path of the shipped copy of that model's checkpoint (default: the row's).")
flags.DEFINE_integer("adapt_steps", 0, "Test-time adaptation: fine-tune each model on each set's shapes (no ground "
                     "truth) for this many steps before scoring; rows are named <model>+tta<steps> (0: off).")
flags.DEFINE_float("adapt_lr", 1e-4, "Learning rate of the test-time adaptation.")
flags.DEFINE_string("align_to", "", "Test-time rotation search (dfmjax.alignment, xyz models): rotate every shape "
                    "of a set's pairs into this reference mesh's frame (a shape posed like the training set) before "
                    "any adaptation and scoring; rows are named <model>+align[+tta<steps>] (empty: off).")
flags.DEFINE_list("align_rounds", None, "Local rounds of the rotation search, in degrees (default: AlignConfig's; "
                  "'none': the global round only).")
flags.DEFINE_bool("render_only", False, "Only re-render the table from the committed records.")
flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory.")
flags.DEFINE_bool("progress", True, "Progress bars.")


def _named(items, flag):
    from dfmjax import preflight

    out = {}
    for it in items:
        if "=" not in it:
            raise preflight.problem("bad flag value", flag, f"{it!r}: expected name=path")
        k, v = it.split("=", 1)
        out[k] = v
    return out


def _set_root(s):
    if s == "faust_test":
        return FLAGS.faust_root, None
    if s == "horse15":
        return FLAGS.horse_root, None
    root = os.path.join(FLAGS.stress_root, s)
    return root, os.path.join(root, "pairs.txt")


def _score(name, ckpt, s, matcher_of, code):
    """Score one (model, set); returns the record (reused when its key matches)."""
    import numpy as np

    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.evaluation import evaluate
    from dfmjax.generalisation import RIGID_SETS, canonical, cell, set_pairs
    from dfmjax.records import PairRecords, reusable_record

    path = os.path.join(FLAGS.records, name, f"{s}.json")
    root, pairs_file = _set_root(s)
    ds = ShapeDataset(root)
    pairs = set_pairs(s, ds, FLAGS.subset, pairs_file)
    matcher, step = matcher_of(ckpt)
    acfg_align = _align_config()
    if acfg_align is not None:
        name = f"{name}+align"
    if FLAGS.adapt_steps:
        name = f"{name}+tta{FLAGS.adapt_steps}"
    if _feature_weight():
        name = f"{name}+fg{_feature_weight():g}"
    if _guided():
        name = f"{name}+guided"
    path = os.path.join(FLAGS.records, name, f"{s}.json")
    key = {"code_key": code, "checkpoint": os.path.relpath(os.path.abspath(ckpt)), "checkpoint_step": step,
           "pairs": [list(p) for p in pairs], "n_landmarks": FLAGS.n_landmarks, "landmark_seed": 0,
           "k_refine": _k_refine(), "root": os.path.relpath(os.path.abspath(root)),
           **({"feature_weight": _feature_weight()} if _feature_weight() else {}),
           **({"refinement": matcher.refinement.record()} if _guided() else {}),
           "adapt": {"steps": FLAGS.adapt_steps, "lr": FLAGS.adapt_lr} if FLAGS.adapt_steps else None}
    if acfg_align is not None:  # absent otherwise, so the records made before the flag keep their keys
        key["align"] = {"reference": os.path.relpath(os.path.abspath(FLAGS.align_to)),
                        "rounds_deg": list(acfg_align.rounds_deg), "seed": acfg_align.seed}
    old = reusable_record(path, key)
    if old is not None:
        print(f"[{name} / {s}] reusing {path}", file=sys.stderr)
        return old
    n_rows = len(ds.landmarks(pairs[0][0]))
    rows = landmark_subset(n_rows, FLAGS.n_landmarks, seed=0) if FLAGS.n_landmarks else None
    targets = sorted({b for _, b in pairs})
    stored = ds  # geodesics come from the meshes as stored (a rotation changes none of them)
    geo_mesh = ((lambda n: stored.mesh(canonical(n))) if s in RIGID_SETS  # noqa: E731
                else stored.mesh if acfg_align is not None else None)
    t0 = time.time()
    os.makedirs(os.path.dirname(path), exist_ok=True)
    adapt_info = align_info = None
    if acfg_align is not None:  # no correspondence file is read; stress.json only for the angle diagnostic
        ds, align_info = _aligned(ds, pairs, matcher, acfg_align, root)
    if FLAGS.adapt_steps:  # on the meshes of the set's pairs; no correspondence file is read
        from dfmjax.adapt import AdaptConfig

        shapes = sorted({n for p in pairs for n in p})
        matcher = matcher.adapted([ds.mesh(n) for n in shapes], AdaptConfig(steps=FLAGS.adapt_steps, lr=FLAGS.adapt_lr),
                                  progress=FLAGS.progress)
        losses = matcher.adapt_losses
        adapt_info = {"shapes": shapes, "wall_s": round(time.time() - t0, 1), "used_ground_truth": False,
                      "loss_first": float(losses[0]), "loss_last": float(losses[-1]),
                      "losses": [round(float(x), 5) for x in losses[::10]]}
    res = evaluate(matcher, ds, pairs, refine=_k_refine() > 0, progress=FLAGS.progress,
                   records_dir=path + ".partial", landmark_rows=rows, geodesic_cutoff=0.0, geodesic_mesh=geo_mesh,
                   self_shapes=targets)
    res.pop("_landmark_errors", None)
    rec = dict(key, set=s, model=name, wall_s=round(time.time() - t0, 1), cell=cell(res), adapt_info=adapt_info,
               align_info=align_info,
               raw=res.get("raw"), zoomout=res.get("zoomout"), geodesics="exact (MMP), truncated rows + full fallback",
               time=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
    from dfmjax.cache import atomic_write_text

    atomic_write_text(path, json.dumps(rec, indent=1))
    PairRecords(path + ".partial", "").remove()
    c = rec["cell"]
    print(f"[{name} / {s}] {c['n_pairs']} pairs in {rec['wall_s']:.0f} s: direct raw {c['direct_raw']:.2f}, "
          f"ZoomOut direct {c['direct_zoomout']:.2f} / symmetric {c['symmetric_zoomout']:.2f} / "
          f"self {c['self_symmetry_zoomout']:.2f}", file=sys.stderr, flush=True)
    return rec


def _align_config():
    """The rotation search's config (None without ``--align_to``)."""
    if not FLAGS.align_to:
        return None
    from dfmjax.alignment import AlignConfig

    if FLAGS.align_rounds is None:
        return AlignConfig()
    rounds = () if FLAGS.align_rounds == ["none"] else tuple(float(r) for r in FLAGS.align_rounds)
    return AlignConfig(rounds_deg=rounds)


def _aligned(ds, pairs, matcher, acfg, root):
    """``ds`` with every shape of ``pairs`` rotated into ``--align_to``'s frame, and the search's record
    (rotations, losses, wall time; the angle to the inverse of the stress rotation, where the set's
    ``stress.json`` records one, as a diagnostic)."""
    import numpy as np

    from dfmjax.alignment import RotatedDataset, align_meshes, rotation_angle_deg
    from dfmjax.mesh import load_mesh
    from dfmjax.stress_sets import inverse_rotations

    truth = inverse_rotations(root)  # read first: a broken manifest fails before the search
    t0 = time.time()
    shapes = sorted({n for p in pairs for n in p})
    found = align_meshes(matcher.model, matcher.params, [ds.mesh(n) for n in shapes], load_mesh(FLAGS.align_to),
                         acfg, progress=FLAGS.progress)
    rots = {n: a.rotation for n, a in zip(shapes, found)}
    info = {"shapes": shapes, "wall_s": round(time.time() - t0, 1), "used_ground_truth": False,
            "rotations": {n: r.tolist() for n, r in rots.items()},
            "loss": {n: a.loss for n, a in zip(shapes, found)},
            "loss_identity": {n: a.loss_identity for n, a in zip(shapes, found)},
            "angle_to_stress_inverse_deg": {n: rotation_angle_deg(rots[n], truth.get(n, np.eye(3))) for n in shapes}}
    return RotatedDataset(ds, rots), info


def _from_robustness(path):
    """The clean pairs into horse15 of a committed robustness JSON, as a cell."""
    import numpy as np

    with open(path) as f:
        d = json.load(f)
    per = [p for p in d["per_pair"] if p["group"] == "clean" and p["target"] == "horse15"]
    m = lambda st, k: float(np.mean([p[st][k] for p in per]))  # noqa: E731
    return {"cell": {"n_pairs": len(per), "direct_raw": m("raw", "direct"), "symmetric_raw": m("raw", "symmetric"),
                     "self_symmetry_raw": None, "direct_zoomout": m("zoomout", "direct"),
                     "symmetric_zoomout": m("zoomout", "symmetric"), "self_symmetry_zoomout": None},
            "checkpoint": d["meta"].get("checkpoint"), "source": os.path.relpath(os.path.abspath(path)),
            "pairs": [[p["source"], p["target"]] for p in per], "n_landmarks": per[0].get("n_direct") if per else None}


def render(models, horse_models, wall_s=None):
    from dfmjax.cache import atomic_write_text
    from dfmjax.generalisation import load_cells, markdown

    # the table is every model with records (a run adds or refreshes its own rows, never drops others')
    names = sorted(d for d in os.listdir(FLAGS.records) if os.path.isdir(os.path.join(FLAGS.records, d)))
    rows = {}
    for n in names:
        cells = load_cells(FLAGS.records, n)
        if not cells:
            continue
        rows[n] = {"checkpoint": models.get(n) or next(iter(cells.values())).get("checkpoint"),
                   "horse_checkpoint": horse_models.get(n),
                   "sets": {s: c["cell"] for s, c in cells.items()},
                   "wall_s": {s: c.get("wall_s") for s, c in cells.items()}}
    shipped = FLAGS.shipped or None
    doc = {"shipped": FLAGS.shipped_checkpoint or (rows[shipped]["checkpoint"] if shipped in rows else None),
           "shipped_model": shipped,
           "rows": rows, "protocol": {
               "subset": FLAGS.subset, "n_landmarks": FLAGS.n_landmarks, "k_refine": _k_refine(),
               "errors": "x100, mean normalised geodesic error (exact MMP) on a fixed random subset of template rows",
               "sets": "dfmjax.generalisation"},
           "command": "python " + " ".join(sys.argv), "wall_s": wall_s}
    md = ("# Generalisation: FAUST_r models on shapes as users bring them\n\n"
          "Each cell: direct raw · direct / symmetric / self-symmetry after ZoomOut (×100; exact geodesics, "
          f"{FLAGS.n_landmarks or 'all'} fixed template rows, pairs: `{FLAGS.subset}` subset). ✓/✗: within 10% of "
          "the same model's faust_test cell (raw direct and ZoomOut direct/symmetric). horse15: horse models "
          "(row name = input), horse10/horse14 -> horse15.\n\n" + markdown(doc) + "\n\n"
          f"Command: `{doc['command']}`\n")
    atomic_write_text(FLAGS.out + ".json", json.dumps(doc, indent=1))
    atomic_write_text(FLAGS.out + ".md", md)
    print(md)


def _k_refine() -> int:
    return 100 if FLAGS.k_refine is None else FLAGS.k_refine


def _feature_weight() -> float:
    return FLAGS.feature_weight or 0.0


def _guided() -> bool:
    return FLAGS.refinement == "guided"


def main(argv):
    cli.start(argv, FLAGS.cache_dir)
    models, horse_models = _named(FLAGS.models, "--models"), _named(FLAGS.horse_models, "--horse_models")
    if FLAGS.render_only:
        return render({}, {})
    from dfmjax import preflight

    preflight.check_float("--feature_weight", _feature_weight(), 0, why="0 is the paper's ZoomOut")
    if FLAGS.refinement not in (None, "paper", "guided"):
        raise preflight.problem("bad flag value", "--refinement", f"{FLAGS.refinement!r}: this script runs paper "
                                "(optionally with --feature_weight) or guided")
    if _guided() and FLAGS.feature_weight is not None:
        raise preflight.problem("conflicting flags", "--refinement", "the guided preset sets its own feature weights: "
                                "drop --feature_weight")
    if FLAGS.align_to:
        from dfmjax.errors import DfmError
        from dfmjax.mesh import load_mesh

        if not os.path.isfile(FLAGS.align_to):
            raise preflight.problem("file not found", FLAGS.align_to, "--align_to names no mesh file")
        load_mesh(FLAGS.align_to)  # a broken reference is one clear error before any work
        try:
            _align_config()
        except (ValueError, DfmError) as e:
            raise preflight.problem("bad flag value", "--align_rounds", f"{FLAGS.align_rounds}: {e}")
    from dfmjax.generalisation import SETS
    from dfmjax.inference import Matcher
    from dfmjax.reporting import code_key

    for s in FLAGS.sets:
        if s not in SETS:
            raise preflight.problem("bad flag value", "--sets", f"{s!r}: choose from {', '.join(SETS)}")
    # the code that makes a record
    code = code_key(modules=["evaluation", "inference", "generalisation"] + (["alignment"] if FLAGS.align_to else []))
    cache = {}

    def matcher_of(ckpt):
        if ckpt not in cache:
            from dfmjax.checkpoint import load_params

            cfg, params, step = load_params(ckpt)
            from dfmjax.refine import RefineConfig

            refinement = Matcher.GUIDED if _guided() else RefineConfig(feature_weight=_feature_weight())
            refinement = dataclasses.replace(refinement, k_end=max(_k_refine(), 1))
            cache[ckpt] = (Matcher(cfg.model, params, k_refine=_k_refine(), refinement=refinement), step)
        return cache[ckpt]

    t0 = time.time()
    for name, ckpt in models.items():
        for s in FLAGS.sets:
            if s != "horse15":
                _score(name, ckpt, s, matcher_of, code)
    if "horse15" in FLAGS.sets:
        for name, ckpt in horse_models.items():
            if ckpt.endswith(".json"):
                if FLAGS.adapt_steps:  # a committed result, nothing to adapt
                    continue
                from dfmjax.cache import atomic_write_text

                path = os.path.join(FLAGS.records, name, "horse15.json")
                os.makedirs(os.path.dirname(path), exist_ok=True)
                atomic_write_text(path, json.dumps(_from_robustness(ckpt), indent=1))
            else:
                _score(name, ckpt, "horse15", matcher_of, code)
    render(models, horse_models, wall_s=round(time.time() - t0, 1))


if __name__ == "__main__":
    cli.run(main)
