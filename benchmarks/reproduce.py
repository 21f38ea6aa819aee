r"""Reproduce the paper's Tables 1-3 on FAUST_r, with baselines measured on the same pairs.

  python benchmarks/reproduce.py --workdir runs/faust_cpu            # CPU config
  python benchmarks/reproduce.py --full --workdir runs/faust_paper   # the paper's config (GPU)

1. Training: reuses ``--workdir`` if it holds a finished run (its latest checkpoint
   is at its config's last step); otherwise trains (or resumes) it with
   ``--config`` through ``dfmjax.train.train``, the code path of
   ``experiments/train.py``.
2. The learned model: ``dfmjax.evaluation.evaluate`` on the FAUST_r test pairs
   (all 380 ordered pairs of tr_reg_080-099 by default), raw and ZoomOut-refined
   (30 -> 100), exact geodesics. Cached under ``<workdir>/reproduce/``, keyed by a
   hash of every library source file (dfmjax.reporting.code_key).
3. Baselines on the same pairs (``dfmjax.baselines``): the plain WKS map refined
   by ZoomOut (the paper's axiomatic "ZoomOut" row); the WKS map with descriptor
   commutativity and the orientation term of Ren et al. 2018 (preserving for the
   direct map, reversing for the symmetric map and the self-symmetry), raw and
   refined by ZoomOut; and pyFM's own pipeline on an evenly spaced SUBSET of
   ``--pyfm_pairs`` pairs (it takes 20-110 s a pair here). Every baseline result
   is cached per pair (``<workdir>/reproduce/baselines_<key>/results.jsonl`` +
   per-landmark errors in ``npz/``; the key holds the library's code hash), so a
   killed run continues where it stopped.
4. Writes ``<out_dir>/reproduce_faust.json`` (``rows``: one object per method with
   ``direct_raw``, ``direct_zoomout``, ``symmetric_zoomout``,
   ``self_symmetry_zoomout`` x100 or null, ``source`` measured/paper, ``n_pairs``;
   ``records``: the per-pair records every number is the mean of: the baselines'
   per-item records inline, the learned model's evaluation in
   ``reproduce_faust_learned.json``), ``reproduce_faust.md`` (the table, paper
   numbers beside ours, target met?) and cumulative-curve figures
   ``reproduce_faust_{direct,symmetric,self_symmetry}.png``.

``--merge_baselines FILE`` runs nothing either: it puts the baseline part (pair subsets,
rows, timing, per-pair records) of FILE, the ``reproduce_faust.json`` of a ``--nolearned``
run, into ``--out_dir``'s ``reproduce_faust.json`` (``baseline_run`` says which run measured
them), then re-renders as ``--from_committed`` does.

``--from_committed`` runs nothing: it re-renders every committed table
(``reproduce_faust.md``, ``robustness.md``, ``demo.md`` in ``--out_dir``) from the
committed per-pair records (dfmjax.rerender.render_committed), and the README
tables marked as rendered from them; cells whose records are not committed read
"no per-pair record". With the default ``--out_dir`` it also runs the two report
renderers beside it (``report_unsupervised.py``: ``unsupervised.md``;
``report_ablation_faust.py``: ``ablation_faust.md``), which read only committed records. The aggregation and the
tables live in dfmjax.reporting, the runs and caches in dfmjax.comparison; this
script only orchestrates them. Which further learned rows the reproduce table shows is this
folder's ledger, ``benchmarks/reproduce_rows.py`` (passed to dfmjax.rerender).

Subsets (``--max_pairs``, ``--baseline_pairs``, ``--pyfm_pairs``) are evenly spaced
over the ordered pair list, so they cover every shape; the axiomatic rows run on
their own subset plus the pyFM pairs (so the pyFM table compares every method on
the same pairs); the JSON lists them. Baseline rows are scored on
``--baseline_landmarks`` of the 5000 template landmarks (a fixed random subset).
Self-symmetry rows use every shape of a method's pairs (the learned model, as
``evaluate`` does) or the source shapes of its pairs (baselines: 20 shapes for
the full 380 pairs).
"""

import dataclasses
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from absl import flags

from dfmjax import cli
from reproduce_rows import EXTRA_LEARNED  # the row ledger of the reproduce table (this folder's)

FLAGS = flags.FLAGS
_HERE = os.path.dirname(os.path.abspath(__file__))
_ROOT = os.path.dirname(_HERE)
flags.DEFINE_string("workdir", None, "Training workdir (default runs/faust_cpu, or runs/faust_paper with --full).")
flags.DEFINE_string("config", os.path.join("experiments", "configs", "faust_cpu.py"),
                    "Config used when the workdir holds no finished run.")
flags.DEFINE_bool("full", False, "The paper's full configuration (experiments/configs/faust_paper.py; for a GPU).")
flags.DEFINE_string("data_root", os.path.join("..", "shared", "data", "FAUST_r"), "FAUST_r root (off + corres/*.vts).")
flags.DEFINE_integer("max_pairs", 0, "Evaluate this many of the 380 ordered test pairs (evenly spaced; 0: all).")
flags.DEFINE_integer("baseline_pairs", -1, "How many of those pairs the axiomatic rows use (-1: all, 0: none; "
                     "the pyFM pairs are added to them).")
flags.DEFINE_integer("baseline_landmarks", 1000,
                     "Score the baseline rows on a fixed random subset of this many of the 5000 template "
                     "landmarks, the same on every pair and method (0: all). Their poor maps need a full exact "
                     "geodesic row per landmark (~65 ms each); the learned model is always scored on all.")
flags.DEFINE_integer("pyfm_pairs", 10, "How many of those pairs the pyFM row uses (0: none).")
flags.DEFINE_bool("use_latest", False, "Evaluate the workdir's latest checkpoint even if its run stopped before "
                  "its last step (recorded as partial in the JSON) instead of resuming the training.")
flags.DEFINE_bool("learned", True, "Evaluate the learned model (--nolearned: baselines only, no checkpoint needed).")
flags.DEFINE_enum("geodesics", "exact", ["exact", "dijkstra"], "exact (MMP) or dijkstra (APPROXIMATE, labelled).")
flags.DEFINE_integer("workers", 1, "Processes for exact geodesic rows.")
flags.DEFINE_float("w_orient", None, "Override the axiomatic orientation weight (default: dfmjax.baselines' default).")
flags.DEFINE_string("out_dir", os.path.join("benchmarks", "results"), "Where the JSON, Markdown and PNGs go.")
flags.DEFINE_string("out_name", "reproduce_faust", "Base name of the outputs.")
flags.DEFINE_integer("ckpt_every", 250, "Training: checkpoint every N steps.")
flags.DEFINE_integer("log_every", 25, "Training: log every N steps.")
flags.DEFINE_integer("val_every", 1000, "Training: score a few training-split pairs every N steps (0: never).")
flags.DEFINE_float("watchdog", 900.0, "Training: exit if no step finishes for this many seconds (0: off).")
flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory (default $DFMJAX_CACHE or ~/.cache/dfmjax).")
flags.DEFINE_bool("progress", True, "Progress bars.")
flags.DEFINE_bool("from_committed", False, "Run nothing: re-render every committed table in --out_dir from the "
                  "committed per-pair records.")
flags.DEFINE_string("merge_baselines", None, "Run nothing but a merge: put the baseline part (pairs, rows, timing, "
                    "per-pair records) of FILE (the reproduce_faust.json of a --nolearned run) into --out_dir's "
                    "reproduce_faust.json, then re-render as --from_committed does.")



def log(msg):
    print(msg, file=sys.stderr, flush=True)


def finished_step(workdir):
    """``(step, steps)`` of a workdir's latest checkpoint and its config's last step, or None."""
    from dfmjax.train import TrainConfig, _manager

    path = os.path.join(workdir, "config.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        cfg = TrainConfig.from_dict(json.load(f))
    step = _manager(workdir).latest_step()
    return (None if step is None else int(step)), int(cfg.steps)


def ensure_trained(workdir, config_path):
    """Reuse a finished run in ``workdir`` or train it; returns a dict describing what happened."""
    from dfmjax.datasets import ShapeDataset
    from dfmjax.evaluation import make_validation_fn
    from dfmjax.train import train

    state = finished_step(workdir)
    if state is not None and state[0] is not None and (state[0] >= state[1] or FLAGS.use_latest):
        partial = state[0] < state[1]
        log(f"[train] reusing the {'PARTIAL' if partial else 'finished'} run in {workdir} (step {state[0]} of {state[1]})")
        return {"workdir": workdir, "reused": True, "step": state[0], "partial": partial, "train_wall_s": 0.0,
                **_run_info(workdir)}
    cfg = cli.load_config_file(config_path)
    if FLAGS["data_root"].present or not cfg.data_root:
        cfg = dataclasses.replace(cfg, data_root=FLAGS.data_root)
    log(f"[train] {'resuming' if state else 'training'} {cfg.steps} steps ({cfg.model.backbone}) in {workdir} "
        f"with {config_path}")
    t0 = time.time()
    ds = ShapeDataset(cfg.data_root)
    val_fn = make_validation_fn(cfg, ds) if FLAGS.val_every > 0 and cfg.n_val_pairs > 0 else None
    train(cfg, workdir, ckpt_every=FLAGS.ckpt_every, log_every=FLAGS.log_every, val_every=max(FLAGS.val_every, 1),
          watchdog_s=FLAGS.watchdog, val_fn=val_fn, progress=FLAGS.progress)
    step = finished_step(workdir)[0]
    return {"workdir": workdir, "reused": False, "step": step, "config": config_path, "train_wall_s": time.time() - t0,
            **_run_info(workdir)}


def _run_info(workdir):
    """What the run in ``workdir`` is: backbone, steps, batch, training wall time from its history."""
    from dfmjax.train import TrainConfig

    with open(os.path.join(workdir, "config.json")) as f:
        cfg = TrainConfig.from_dict(json.load(f))
    info = {"backbone": cfg.model.backbone, "backbone_cfg": [list(x) for x in cfg.model.backbone_cfg],
            "steps": cfg.steps, "batch_pairs": cfg.batch_pairs, "k": cfg.model.k, "lam": cfg.model.lam}
    from dfmjax.train import history_span_s

    span = history_span_s(workdir)
    if span is not None:
        info["history_span_s"] = span  # first to last logged step (resumes included)
    return info



def plot_curves(curves, out_dir, name, n_pairs):
    from dfmjax import reporting as rep
    from dfmjax.viz import plot_cumulative_curves

    paths = {}
    titles = {"direct": "FAUST_r direct maps", "symmetric": "FAUST_r symmetric maps", "self_symmetry": "FAUST_r self-symmetry"}
    for kind, title in titles.items():
        c = {}
        for method, errs in curves.items():
            for stage, label in (("raw", "raw"), ("zoomout", "+ ZoomOut")):
                e = errs.get(f"{kind}_{stage}")
                if e is not None and len(e):
                    c[f"{rep.SHORT.get(method, method)} {label} [{n_pairs.get(method, '?')}]"] = e
        if c:
            paths[kind] = plot_cumulative_curves(c, os.path.join(out_dir, f"{name}_{kind}.png"), title=title)
    return paths



def from_committed(out_dir):
    """Re-render every committed table in ``out_dir`` from its committed per-pair records (the
    reproduce table's further learned rows: the ledger ``benchmarks/reproduce_rows.py``)."""
    from dfmjax.cache import atomic_write_text
    from dfmjax.rerender import refresh_readme, render_committed

    summary_path = os.path.join(out_dir, "reproduce_faust.json")
    if os.path.isfile(summary_path):  # the further learned rows, machine-readable beside the run's own
        import json

        from dfmjax.reporting import LEARNED
        from dfmjax.rerender import extra_learned_rows, learned_row_400

        with open(summary_path) as f:
            summary = json.load(f)
        rows = dict(summary.get("rows") or {}, **extra_learned_rows(out_dir, EXTRA_LEARNED))
        if LEARNED in rows:  # the committed checkpoint's row: its 400-pair columns from its records' companion
            files = (summary.get("records") or {}).get("learned_files")
            rows[LEARNED] = dict(rows[LEARNED], **learned_row_400(out_dir, files))
        if rows != summary.get("rows"):
            summary["rows"] = rows
            atomic_write_text(summary_path, json.dumps(summary, indent=1))
            log(f"wrote the further learned rows into {summary_path}")
    texts = render_committed(out_dir, EXTRA_LEARNED)
    for name, text in texts.items():
        atomic_write_text(os.path.join(out_dir, name), text)
        log(f"re-rendered {os.path.join(out_dir, name)} from the committed records")
    readme = os.path.join(_ROOT, "README.md")
    if os.path.abspath(out_dir) == os.path.join(_ROOT, "benchmarks", "results"):
        import subprocess

        for script in ("report_unsupervised.py", "report_ablation_faust.py"):
            p = subprocess.run([sys.executable, os.path.join(_HERE, script)], capture_output=True, text=True)
            if p.returncode:
                from dfmjax.errors import DfmError

                raise DfmError(f"{script} failed: {p.stderr.strip()[-500:]}")
            log(f"re-rendered by {script}")
    if os.path.abspath(out_dir) == os.path.join(_ROOT, "benchmarks", "results") and os.path.isfile(readme):
        with open(readme) as f:
            old = f.read()
        new = refresh_readme(old, texts)
        if new != old:
            atomic_write_text(readme, new)
            log(f"refreshed the README tables rendered from them ({readme})")
    return texts


#: Keys of a run's ``timing`` that belong to the baseline rows (the rest is the learned model's).
_BASELINE_TIMING = ("wks", "axiomatic", "axiomatic_self", "pyfm", "pyfm_self")


def merge_baselines(src_path, out_dir):
    """Replace the baseline part of ``out_dir/reproduce_faust.json`` (pair subsets,
    landmarks, rows, timing) by that of the ``--nolearned`` run summarised in
    ``src_path``, keeping its per-item records, so that every baseline cell can be
    re-derived from committed records; the learned rows keep their own record files.
    The merged summary says which run measured what (``baseline_run``)."""
    from dfmjax.comparison import atomic_json
    from dfmjax.errors import DfmError
    from dfmjax.reporting import BASELINE_SPECS, LEARNED_RECORD_FILES

    dst_path = os.path.join(out_dir, "reproduce_faust.json")
    for path in (src_path, dst_path):
        if not os.path.isfile(path):
            raise DfmError(f"{path}: no such file")
    with open(src_path) as f:
        src = json.load(f)
    with open(dst_path) as f:
        dst = json.load(f)
    items = (src.get("records") or {}).get("baselines")
    if not items:
        raise DfmError(f"{src_path}: holds no baseline records (run reproduce.py --nolearned with baseline pairs)")
    if (src.get("pairs") or {}).get("learned"):
        raise DfmError(f"{src_path}: a run with the learned model; merge the summary of a --nolearned run")
    # the whole baseline section is replaced: pairs, landmarks, rows, timing, records
    for key in ("baseline_subset", "pyfm_subset", "baselines", "pyfm"):
        dst["pairs"][key] = src["pairs"][key]
    dst["baseline_landmarks"] = src.get("baseline_landmarks")
    dst["pyfm_note"] = src.get("pyfm_note")
    for key in ("on_pyfm_subset", "on_baseline_subset"):  # the same-pairs tables (a --nolearned run has no
        dst[key] = src.get(key)                           # baseline-subset table beside a learned row)
    for name in BASELINE_SPECS:
        if name in src["rows"]:
            dst["rows"][name] = src["rows"][name]
        else:
            dst["rows"].pop(name, None)
    def baseline_key(k):
        return k in _BASELINE_TIMING or k.startswith("prepare")  # prepare_*: the baselines' per-shape preparation

    timing = {k: v for k, v in dst.get("timing", {}).items() if not baseline_key(k)}
    timing.update({k: v for k, v in src.get("timing", {}).items() if baseline_key(k)})
    dst["timing"] = timing
    learned_files = (dst.get("records") or {}).get("learned_files") or \
        [f for f in LEARNED_RECORD_FILES if os.path.isfile(os.path.join(out_dir, f))]
    dst["records"] = {"learned_files": learned_files, "baselines": items}
    dst["baseline_config"] = src.get("baseline_config", dst.get("baseline_config"))
    dst["baseline_run"] = {k: src.get(k) for k in ("command", "started", "finished", "wall_s", "code_key", "machine",
                                                  "compute_s_total")}
    dst["baseline_run"]["note"] = ("the baseline rows, their timing and per-pair records come from this run "
                                   "(merged by reproduce.py --merge_baselines); the learned rows from their own "
                                   "record files; compute_s_total above is the original run's")
    atomic_json(dst_path, dst)
    log(f"merged {len(items)} baseline records of {src_path} into {dst_path}")


def main(argv):
    if FLAGS.merge_baselines:
        merge_baselines(FLAGS.merge_baselines, FLAGS.out_dir)
        from_committed(FLAGS.out_dir)
        return
    if FLAGS.from_committed:
        if len(argv) > 1:
            raise SystemExit(f"error: unexpected arguments {argv[1:]}")
        from_committed(FLAGS.out_dir)
        return
    import jax
    import numpy as np

    from dfmjax import reporting as rep
    from dfmjax.baselines import AxiomaticConfig
    from dfmjax.cache import atomic_write_text
    from dfmjax.comparison import atomic_json, cache_key, evaluate_learned, run_baselines, timing_summary
    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.geodesic import GeodesicDistances

    cli.start(argv, FLAGS.cache_dir)
    t_start = time.time()
    load_start = os.getloadavg()[0]  # recorded beside the timings: was the machine quiet?
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    config_path = FLAGS.config
    if FLAGS.full and not FLAGS["config"].present:
        config_path = os.path.join("experiments", "configs", "faust_paper.py")
    workdir = FLAGS.workdir or os.path.join("runs", "faust_paper" if FLAGS.full else "faust_cpu")
    ds = ShapeDataset(FLAGS.data_root)
    all_pairs = ds.pairs("test")
    pairs = rep.subset(all_pairs, FLAGS.max_pairs if FLAGS.max_pairs > 0 else -1)
    p_pairs = rep.subset(pairs, FLAGS.pyfm_pairs)
    b_pairs = rep.subset(pairs, FLAGS.baseline_pairs)
    if b_pairs and p_pairs:  # the axiomatic rows also cover the pyFM pairs, so that table compares like with like
        keep = set(b_pairs) | set(p_pairs)
        b_pairs = [p for p in pairs if p in keep]
    pyfm_note, pyfm_maps = None, None
    if p_pairs:
        try:
            from pyfm_peer import pyfm_maps  # benchmarks/pyfm_peer.py, beside this script (needs pyFM)

            import pyFM  # noqa: F401  (the test extra ``pyfmaps``)
        except ImportError:
            pyfm_note = "pyFM (PyPI pyfmaps, the test extra) is not installed: no pyFM row"
            log(f"[pyfm] {pyfm_note}")
            p_pairs = []
    log(f"[pairs] learned {len(pairs) if FLAGS.learned else 0}, baselines {len(b_pairs)}, pyFM {len(p_pairs)} "
        f"of {len(all_pairs)} test pairs")

    geo = {}

    def geo_of(n):
        if n not in geo:
            geo[n] = GeodesicDistances(ds.mesh(n), mode=FLAGS.geodesics, workers=FLAGS.workers)
        return geo[n]

    curves, timing = {}, {}
    training = {"workdir": workdir, "skipped": True}
    learned, learned_file = None, f"{FLAGS.out_name}_learned.json"
    if FLAGS.learned:
        training = ensure_trained(workdir, config_path)
        t0 = time.time()
        learned = evaluate_learned(workdir, training["step"], ds, pairs, geodesics=FLAGS.geodesics,
                                   workers=FLAGS.workers, progress=FLAGS.progress, log=log)
        timing["learned_eval_s"] = float(learned.get("wall_time_s", time.time() - t0))
        lm = learned.pop("_landmark_errors")
        curves[rep.LEARNED] = {f"{k}_{s}": v for s, d in lm.items() for k, v in d.items()}

    n_template = len(ds.landmarks(all_pairs[0][0]))
    b_lm_rows = landmark_subset(n_template, FLAGS.baseline_landmarks)  # the same draw as robustness.py's
    cfg = AxiomaticConfig()
    if FLAGS.w_orient is not None:
        cfg = dataclasses.replace(cfg, w_orient=FLAGS.w_orient)
    cache_root = os.path.join(workdir, "reproduce", "baselines_" + cache_key(
        {"cfg": cfg.to_dict(), "geo": FLAGS.geodesics, "root": ds.root, "landmarks": int(b_lm_rows.sum()), "v": 2}))
    items = []
    if b_pairs or p_pairs:
        cache, prep_times, keys = run_baselines(ds, geo_of, b_pairs, p_pairs, cfg, cache_root, b_lm_rows,
                                                pyfm_maps=pyfm_maps, progress=FLAGS.progress, log=log)
        items = [cache.done[k] for k in keys if cache.has(*k)]
        timing.update(timing_summary(cache, prep_times, keys))
        for name, (method, self_method, which) in rep.BASELINE_SPECS.items():
            plist = b_pairs if which == "baselines" else p_pairs
            ks = [(method, rep.item_name(a, b)) for a, b in plist]
            ks += [(self_method, a) for a in sorted({a for a, _ in plist})] if self_method else []
            lm_b = {}
            for m, it in ks:
                if cache.has(m, it):
                    for k, v in cache.errors(m, it).items():
                        lm_b.setdefault(k, []).append(v)
            if lm_b:
                curves[name] = {k: np.concatenate(v) for k, v in lm_b.items()}

    subsets = {}
    if p_pairs:
        subsets["on_pyfm_subset"] = p_pairs
    if b_pairs and learned is not None and len(b_pairs) < len(pairs):
        subsets["on_baseline_subset"] = b_pairs
    learned_records = [(learned_file, learned)] if learned is not None else []
    table = rep.reproduce_table(learned_records, items, b_pairs, p_pairs, subsets)
    rows = table["rows"]
    if rep.LEARNED in rows:
        rows[rep.LEARNED]["checkpoint_step"] = training["step"]

    os.makedirs(FLAGS.out_dir, exist_ok=True)
    figures = plot_curves(curves, FLAGS.out_dir, FLAGS.out_name, {k: v.get("n_pairs") for k, v in rows.items()})
    if learned is not None:
        atomic_json(os.path.join(FLAGS.out_dir, learned_file), learned)
    result = {
        "benchmark": "reproduce_faust",
        "command": " ".join(["python"] + sys.argv),
        "started": started,
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "jax_version": jax.__version__,
                    "jax_backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()]},
        "data_root": ds.root,
        "geodesics": FLAGS.geodesics if FLAGS.geodesics == "exact" else "dijkstra (APPROXIMATE)",
        "code_key": rep.code_key(),
        "training": training,
        "config": config_path,
        "pairs": {"test_total": len(all_pairs), "learned": len(pairs) if FLAGS.learned else 0,
                  "baselines": len(b_pairs), "pyfm": len(p_pairs),
                  "pyfm_subset": [list(p) for p in p_pairs],
                  "baseline_subset": [list(p) for p in b_pairs] if len(b_pairs) < len(pairs) else "all evaluated pairs",
                  "learned_subset": [list(p) for p in pairs] if len(pairs) < len(all_pairs) else "all 380"},
        "rows": rows,
        "targets": rep.TARGETS,
        "target_met": table["target_met"],
        "on_pyfm_subset": table.get("on_pyfm_subset"),
        "on_baseline_subset": table.get("on_baseline_subset"),
        "baseline_landmarks": int(b_lm_rows.sum()),
        "pyfm_note": pyfm_note,
        "timing": timing,
        "baseline_config": cfg.to_dict(),
        "baseline_cache": cache_root if items else None,
        "figures": figures,
        "records": {"learned_files": [learned_file] if learned is not None else [], "baselines": items},
    }
    result["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    result["wall_s"] = time.time() - t_start
    result["load_average_1m"] = {"start": load_start, "end": os.getloadavg()[0]}
    # A resumed run's wall time covers only this invocation: add up what every part cost when it ran.
    result["compute_s_total"] = float(
        rep._train_s(training) + timing.get("learned_eval_s", 0.0)
        + sum(v["total_s"] + v.get("score_total_s", 0.0) for v in timing.values() if isinstance(v, dict) and "total_s" in v))
    json_path = os.path.join(FLAGS.out_dir, f"{FLAGS.out_name}.json")
    atomic_json(json_path, result)
    names = {learned_file: f"`{learned_file}`", "records": f"`{FLAGS.out_name}.json` (`records`)"}
    md = rep.reproduce_markdown(result, table, FLAGS.out_name, names)
    atomic_write_text(os.path.join(FLAGS.out_dir, f"{FLAGS.out_name}.md"), md)
    print(md)
    log(f"wrote {json_path}, {FLAGS.out_name}.md and {len(figures)} figures in {FLAGS.out_dir}")


if __name__ == "__main__":
    cli.run(main)
