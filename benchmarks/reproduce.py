r"""Reproduce the paper's Tables 1-3 on FAUST_r, with baselines measured on the same pairs.

  python benchmarks/reproduce.py --workdir runs/faust_cpu            # CPU config
  python benchmarks/reproduce.py --full --workdir runs/faust_paper   # the paper's config (GPU)

1. Training: reuses ``--workdir`` if it holds a finished run (its latest checkpoint
   is at its config's last step); otherwise trains (or resumes) it with
   ``--config`` through ``dfmjax.train.train``, the code path of
   ``experiments/train.py``.
2. The learned model: ``dfmjax.evaluation.evaluate`` on the FAUST_r test pairs
   (all 380 ordered pairs of tr_reg_080-099 by default), raw and ZoomOut-refined
   (30 -> 100), exact geodesics. Cached under ``<workdir>/reproduce/``.
3. Baselines on the same pairs (``dfmjax.baselines``): the plain WKS map refined
   by ZoomOut (the paper's axiomatic "ZoomOut" row); the WKS map with descriptor
   commutativity and the orientation term of Ren et al. 2018 (preserving for the
   direct map, reversing for the symmetric map and the self-symmetry), raw and
   refined by ZoomOut; and pyFM's own pipeline on an evenly spaced SUBSET of
   ``--pyfm_pairs`` pairs (it takes 20-110 s a pair here). Every baseline result
   is cached per pair (``<workdir>/reproduce/baselines_<key>/results.jsonl`` +
   per-landmark errors in ``npz/``), so a killed run continues where it stopped.
4. Writes ``<out_dir>/reproduce_faust.json`` (``rows``: one object per method with
   ``direct_raw``, ``direct_zoomout``, ``symmetric_zoomout``,
   ``self_symmetry_zoomout`` x100 or null, ``source`` measured/paper, ``n_pairs``),
   ``reproduce_faust.md`` (the table, paper numbers beside ours, target met?) and
   cumulative-curve figures ``reproduce_faust_{direct,symmetric,self_symmetry}.png``.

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
import hashlib
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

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

#: Paper numbers (x100, FAUST_r), as docs/method.md §4 defines them. For refinement methods other than ZoomOut the
#: number sits in the column of the method's final (refined) map; see each row's note.
PAPER_ROWS = {
    "Ours (paper)": dict(direct_raw=3.1, direct_zoomout=1.9, symmetric_zoomout=3.0, self_symmetry_zoomout=2.6,
                         note="Tables 1-3"),
    "GeomFmap (paper)": dict(direct_raw=3.2, direct_zoomout=1.9, note="Table 1"),
    "BCICP (paper)": dict(direct_zoomout=7.4, symmetric_zoomout=19.0, self_symmetry_zoomout=4.4,
                          note="Tables 1-3; refined by BCICP itself, not ZoomOut"),
    "ZoomOut (paper)": dict(direct_zoomout=23.0, note="Table 1; axiomatic ZoomOut from a descriptor map"),
    "MapTree (paper)": dict(symmetric_zoomout=11.0, self_symmetry_zoomout=3.7, note="Tables 2-3; MapTree's own maps"),
    "GIS (paper)": dict(self_symmetry_zoomout=7.3, note="Table 3"),
}
COLUMNS = ("direct_raw", "direct_zoomout", "symmetric_zoomout", "self_symmetry_zoomout")
EXTRA_COLUMNS = ("symmetric_raw", "self_symmetry_raw")
TARGETS = {c: PAPER_ROWS["Ours (paper)"][c] for c in COLUMNS}
COLUMN_LABELS = {"direct_raw": "direct raw", "direct_zoomout": "direct + ZO", "symmetric_zoomout": "symmetric + ZO",
                 "self_symmetry_zoomout": "self-symmetry + ZO"}

LEARNED = "Ours (dfmjax, learned)"
WKS_ZO = "ZoomOut from WKS (dfmjax)"
AXIOMATIC = "WKS + orientation term + ZoomOut (dfmjax, Ren et al. 2018)"
PYFM = "pyFM 1.3 WKS + orientation term + ZoomOut"
#: Legend labels of the curves.
SHORT = {LEARNED: "Ours", WKS_ZO: "WKS map", AXIOMATIC: "WKS + orientation", PYFM: "pyFM"}


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def subset(items, n):
    """``n`` evenly spaced items (all if ``n`` < 0 or >= len)."""
    import numpy as np

    items = list(items)
    if n < 0 or n >= len(items):
        return items
    if n == 0:
        return []
    idx = np.unique(np.round(np.linspace(0, len(items) - 1, n)).astype(int))
    return [items[i] for i in idx]


def _key(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _atomic_json(path, obj):
    from dfmjax.cache import atomic_write_text

    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


# ----------------------------------------------------------------------------------------
# Training
# ----------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------
# The learned model (cached as a whole)
# ----------------------------------------------------------------------------------------
def evaluate_learned(workdir, step, ds, pairs):
    import numpy as np

    from dfmjax.evaluation import evaluate
    from dfmjax.inference import Matcher

    key = _key({"step": step, "pairs": pairs, "geodesics": FLAGS.geodesics, "root": ds.root, "v": 1})
    base = os.path.join(workdir, "reproduce", f"learned_{key}")
    if os.path.isfile(base + ".json") and os.path.isfile(base + ".npz"):
        log(f"[learned] reusing {base}.json")
        with open(base + ".json") as f:
            res = json.load(f)
        with np.load(base + ".npz") as z:
            res["_landmark_errors"] = {}
            for k in z.files:
                stage, kind = k.split("/")
                res["_landmark_errors"].setdefault(stage, {})[kind] = z[k]
        return res
    log(f"[learned] evaluating step {step} on {len(pairs)} pairs ({FLAGS.geodesics} geodesics)")
    matcher = Matcher.from_checkpoint(workdir)
    res = evaluate(matcher, ds, pairs, geodesics=FLAGS.geodesics, refine=True, progress=FLAGS.progress,
                   workers=FLAGS.workers)
    from dfmjax.cache import atomic_save_npz

    lm = res.pop("_landmark_errors")
    atomic_save_npz(base + ".npz", **{f"{s}/{k}": np.asarray(v, np.float32) for s, d in lm.items() for k, v in d.items()})
    _atomic_json(base + ".json", res)
    res["_landmark_errors"] = lm
    return res


def learned_row(res):
    z, r = res["zoomout"], res["raw"]
    return {
        "direct_raw": r["direct"], "direct_zoomout": z["direct"], "symmetric_zoomout": z["symmetric"],
        "self_symmetry_zoomout": z["self_symmetry"], "symmetric_raw": r["symmetric"], "self_symmetry_raw": r["self_symmetry"],
    }


# ----------------------------------------------------------------------------------------
# Baselines (cached per pair / per shape)
# ----------------------------------------------------------------------------------------
class BaselineCache:
    """``results.jsonl`` (one line per finished item) + ``npz/<method>/<item>.npz`` per-landmark errors."""

    def __init__(self, root):
        self.root = root
        os.makedirs(os.path.join(root, "npz"), exist_ok=True)
        self.path = os.path.join(root, "results.jsonl")
        self.done = {}
        if os.path.isfile(self.path):
            with open(self.path) as f:
                for line in f:
                    try:
                        rec = json.loads(line)
                    except ValueError:
                        continue  # a line cut by a kill
                    if os.path.isfile(self._npz(rec["method"], rec["item"])):
                        self.done[(rec["method"], rec["item"])] = rec

    def _npz(self, method, item):
        return os.path.join(self.root, "npz", method, item + ".npz")

    def has(self, method, item):
        return (method, item) in self.done

    def put(self, method, item, errors, record):
        import numpy as np

        from dfmjax.cache import atomic_save_npz

        os.makedirs(os.path.dirname(self._npz(method, item)), exist_ok=True)
        atomic_save_npz(self._npz(method, item), **{k: np.asarray(v, np.float32) for k, v in errors.items()})
        rec = dict(record, method=method, item=item)
        with open(self.path, "a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.done[(method, item)] = rec

    def errors(self, method, item):
        import numpy as np

        with np.load(self._npz(method, item)) as z:
            return {k: z[k] for k in z.files}


def _score(ds, geo_of, maps, a, b, rows=None):
    """Per-landmark errors ``{"<kind>_<stage>": (L,)}`` and means x100 of axiomatic_maps/pyfm_maps output,
    on the template rows ``rows`` (``(5000,) bool``; None: all)."""
    from dfmjax.metrics import landmark_errors

    errs, means = {}, {}
    for kind, m in maps.items():
        tgt = a if kind == "self_symmetry" else b
        gt = ds.ground_truth(a, tgt, kind, rows)
        for stage in ("raw", "zoomout"):
            if m.get(stage) is None:
                continue
            e = landmark_errors(m[stage], gt, geo_of(tgt))
            errs[f"{kind}_{stage}"] = e
            means[f"{kind}_{stage}"] = float(100 * e.mean())
    return errs, means


def _timing(maps):
    t = {"total_s": float(sum(m["time_s"] for m in maps.values()))}
    for kind, m in maps.items():
        t[f"{kind}_s"] = float(m["time_s"])
        if "solve" in m:
            t[f"{kind}_solve_s"] = float(m["solve"]["solve_s"])
            t[f"{kind}_pointmaps_s"] = float(m["solve"]["pointmap_s"])
            t[f"{kind}_iterations"] = int(m["solve"]["iterations"])
    return t


def run_baselines(ds, geo_of, pairs, pyfm_pairs, cfg, cache_root, rows=None):
    from tqdm import tqdm

    from pyfm_peer import pyfm_maps  # benchmarks/, beside this script

    from dfmjax import baselines as bl

    cache = BaselineCache(cache_root)
    prepared, prep_times = {}, {}

    def prep(n):
        if n not in prepared:
            t0 = time.perf_counter()
            prepared[n] = bl.prepare_shape(ds.mesh(n), ds.basis(n, max(cfg.k_descr, cfg.k_refine)), cfg)
            prep_times[n] = time.perf_counter() - t0
        return prepared[n]

    work = []
    for a, b in pairs:
        work.append(("wks", (a, b)))
        work.append(("axiomatic", (a, b)))
    for a in sorted({a for a, _ in pairs}):
        work.append(("axiomatic_self", (a, None)))
    for a, b in pyfm_pairs:
        work.append(("pyfm", (a, b)))
    for a in sorted({a for a, _ in pyfm_pairs}):
        work.append(("pyfm_self", (a, None)))
    todo = [w for w in work if not cache.has(w[0], _item(*w[1]))]
    log(f"[baselines] {len(work) - len(todo)} of {len(work)} items cached in {cache_root}; {len(todo)} to do")
    pyfm_meshes = {}
    for method, (a, b) in tqdm(todo, desc="baselines", disable=not FLAGS.progress, file=sys.stderr):
        item = _item(a, b)
        if method == "wks":
            maps = bl.axiomatic_maps(prep(a), prep(b), cfg, kinds=("direct",), orientation_term=False)
        elif method == "axiomatic":
            maps = bl.axiomatic_maps(prep(a), prep(b), cfg, kinds=("direct", "symmetric"))
        elif method == "axiomatic_self":
            maps = bl.axiomatic_maps(prep(a), None, cfg, kinds=("self_symmetry",))
        elif method == "pyfm":
            maps = pyfm_maps(ds.mesh_path(a), ds.mesh_path(b), kinds=("direct", "symmetric"), cfg=cfg,
                             meshes=pyfm_meshes)
        elif method == "pyfm_self":
            maps = pyfm_maps(ds.mesh_path(a), None, kinds=("self_symmetry",), cfg=cfg, meshes=pyfm_meshes)
        t_score = time.perf_counter()
        errs, means = _score(ds, geo_of, maps, a, b if b is not None else a, rows)
        timing = dict(_timing(maps), score_s=time.perf_counter() - t_score)  # geodesics: not part of total_s
        cache.put(method, item, errs, {"source": a, "target": b, "errors": means, "timing": timing})
    return cache, prep_times, [(m, _item(*ab)) for m, ab in work]


def _item(a, b):
    return a if b is None else f"{a}__{b}"


def baseline_rows(cache, pairs, pyfm_pairs, restrict=None):
    """Rows (means over the cached items) and per-landmark errors for the curves."""
    import numpy as np

    specs = {
        WKS_ZO: (["wks"], pairs, None),
        AXIOMATIC: (["axiomatic"], pairs, "axiomatic_self"),
        PYFM: (["pyfm"], pyfm_pairs, "pyfm_self"),
    }
    rows, curves = {}, {}
    for name, (methods, plist, self_method) in specs.items():
        if restrict is not None:
            if not restrict <= set(plist):
                continue  # a method that did not run on every pair of the subset has no row there
            plist = [p for p in plist if p in restrict]
        if not plist:
            continue
        per = {}
        lm = {}
        items = [(methods[0], _item(a, b)) for a, b in plist]
        if self_method:
            items += [(self_method, a) for a in sorted({a for a, _ in plist})]
        for method, item in items:
            if not cache.has(method, item):
                continue
            for k, v in cache.done[(method, item)]["errors"].items():
                per.setdefault(k, []).append(v)
            if restrict is None:
                for k, v in cache.errors(method, item).items():
                    lm.setdefault(k, []).append(v)
        row = {c: (float(np.mean(per[c])) if c in per else None) for c in COLUMNS + EXTRA_COLUMNS}
        row.update(source="measured", n_pairs=len(plist),
                   n_shapes_self_symmetry=len(per.get("self_symmetry_zoomout", [])))
        rows[name] = row
        curves[name] = {k: np.concatenate(v) for k, v in lm.items()}
    return rows, curves


def timing_summary(cache, prep_times, keys):
    """Mean / median / total compute time per baseline method over this run's items ``keys``."""
    import numpy as np

    out = {}
    by = {}
    for method, item in keys:
        if cache.has(method, item):
            by.setdefault(method, []).append(cache.done[(method, item)]["timing"])
    for method, ts in by.items():
        keys = sorted({k for t in ts for k in t})
        out[method] = {k: float(np.mean([t[k] for t in ts if k in t])) for k in keys}
        out[method]["n_items"] = len(ts)
        out[method]["total_s"] = float(np.sum([t["total_s"] for t in ts]))
        out[method]["mean_total_s"] = float(np.mean([t["total_s"] for t in ts]))
        out[method]["median_total_s"] = float(np.median([t["total_s"] for t in ts]))
        out[method]["score_total_s"] = float(np.sum([t.get("score_s", 0.0) for t in ts]))
    if prep_times:
        out["prepare_shape_s_mean"] = float(np.mean(list(prep_times.values())))
        out["prepare_shapes"] = len(prep_times)
    return out


# ----------------------------------------------------------------------------------------
# Outputs
# ----------------------------------------------------------------------------------------
def _fmt(v):
    return "–" if v is None else f"{v:.2f}" if v < 10 else f"{v:.1f}"


def _train_s(training):
    """Training wall time: this invocation's, or the reused run's as its history logged it."""
    if training.get("reused"):
        return float(training.get("history_span_s") or 0.0)
    return float(training.get("train_wall_s", 0.0))


def markdown(result):
    rows = result["rows"]
    lines = [
        f"# FAUST_r: direct, symmetric and self-symmetry errors (x100, {result['geodesics']} geodesics)",
        "",
        f"Command: `{result['command']}`  ",
        f"Run: {result['started']} - {result['finished']}, wall time {result['wall_s'] / 60:.1f} min "
        f"(all parts, cached ones included, as they ran: {result.get('compute_s_total', 0) / 60:.1f} min; "
        f"training {_train_s(result['training']) / 60:.1f} min"
        f"{' when it ran (reused; first to last step in history.jsonl)' if result['training'].get('reused') else ''}), "
        f"machine: {result['machine']['platform']}, {result['machine']['cpu_count']} CPUs, "
        f"jax {result['machine']['jax_version']} on {result['machine']['jax_backend']}.",
        "",
        f"CPU budget of the issue (90 min on this 2-core machine, CPU config, all parts): "
        f"{'met' if result.get('compute_s_total', 0) <= 90 * 60 else 'NOT met'} "
        f"({result.get('compute_s_total', 0) / 60:.0f} min as the parts ran; the machine was shared while they ran).",
        "",
        "| method | source | pairs | direct raw | direct + ZoomOut | symmetric + ZoomOut | self-symmetry + ZoomOut | target met? |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in rows.items():
        cells = []
        for c in COLUMNS:
            v = row.get(c)
            if name == LEARNED:
                cells.append(f"**{_fmt(v)}** (paper {_fmt(TARGETS[c])})")
            else:
                cells.append(_fmt(v))
        if name == LEARNED:
            met = result["target_met"]
            ok = sum(1 for c in COLUMNS if met.get(c))
            parts = []
            for c in COLUMNS:
                if met.get(c) is None:
                    continue
                gap = row[c] - TARGETS[c]
                parts.append(f"{COLUMN_LABELS[c]} {'yes' if met[c] else f'no (+{gap:.2f})'}")
            target = f"{ok}/4: " + ", ".join(parts)
        else:
            target = "–"
        pairs = row.get("n_pairs", "–") if row["source"] == "measured" else "380"
        lines.append(f"| {name} | {row['source']} | {pairs} | " + " | ".join(cells) + f" | {target} |")
    lines += [
        "",
        "Curves (cumulative geodesic error, [n] = pairs): " + ", ".join(f"`{FLAGS.out_name}_{k}.png`" for k in result.get("figures", {})) + ".",
        "",
        "Paper rows: the number of a method refined by something other than ZoomOut (BCICP, MapTree) sits in "
        "the column of its final map. Self-symmetry: every shape of the pairs (learned) or the source shapes of "
        "the pairs (baselines).",
        "",
        f"Landmarks: the learned model is scored on all template landmarks; the baselines on "
        f"{result.get('baseline_landmarks', 'all')} of them (a fixed random subset, the same on every pair; an unbiased "
        "estimate of the all-landmark mean that bounds the exact-geodesic cost of their far-off matches).",
    ]
    for key, label in (("on_baseline_subset", "baselines"), ("on_pyfm_subset", "pyfm")):
        sub = result.get(key)
        if not sub:
            continue
        lines += ["", f"On the {label} subset ({result['pairs'][label]} pairs, listed in the JSON), every measured "
                  "row on the same pairs:", "",
                  "| method | direct raw | direct + ZoomOut | symmetric + ZoomOut | self-symmetry + ZoomOut |",
                  "|---|---|---|---|---|"]
        for name, row in sub.items():
            lines.append(f"| {name} | " + " | ".join(_fmt(row.get(c)) for c in COLUMNS) + " |")
    t = result.get("timing", {})
    if t:
        lines += ["", "Time per item (mean and median; the first item of a run includes compilation; "
                  "on the machine of the run that computed it):", ""]
        names = {"wks": WKS_ZO + " (direct map, per pair)", "axiomatic": AXIOMATIC + " (direct + symmetric, per pair)",
                 "axiomatic_self": AXIOMATIC + " (self-symmetry, per shape)", "pyfm": PYFM + " (direct + symmetric, per pair)",
                 "pyfm_self": PYFM + " (self-symmetry, per shape)"}
        for k, label in names.items():
            if k in t:
                lines.append(f"- {label}: {t[k]['mean_total_s']:.1f} s / {t[k]['median_total_s']:.1f} s "
                             f"({t[k]['n_items']} items)")
        if "learned_eval_s" in t:
            lines.append(f"- {LEARNED}: evaluation {t['learned_eval_s'] / 60:.1f} min for {rows[LEARNED]['n_pairs']} pairs "
                         "(raw + ZoomOut, direct + symmetric, and self-symmetry)")
    return "\n".join(lines) + "\n"


def plot_curves(curves, out_dir, name, n_pairs):
    from dfmjax.viz import plot_cumulative_curves

    paths = {}
    titles = {"direct": "FAUST_r direct maps", "symmetric": "FAUST_r symmetric maps", "self_symmetry": "FAUST_r self-symmetry"}
    for kind, title in titles.items():
        c = {}
        for method, errs in curves.items():
            for stage, label in (("raw", "raw"), ("zoomout", "+ ZoomOut")):
                e = errs.get(f"{kind}_{stage}")
                if e is not None and len(e):
                    c[f"{SHORT.get(method, method)} {label} [{n_pairs.get(method, '?')}]"] = e
        if c:
            paths[kind] = plot_cumulative_curves(c, os.path.join(out_dir, f"{name}_{kind}.png"), title=title)
    return paths


def main(argv):
    import jax
    import numpy as np

    from dfmjax import cache as dcache
    from dfmjax.baselines import AxiomaticConfig
    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.errors import DfmError
    from dfmjax.geodesic import GeodesicDistances

    cli.start(argv, FLAGS.cache_dir)
    t_start = time.time()
    started = time.strftime("%Y-%m-%dT%H:%M:%S")
    config_path = FLAGS.config
    if FLAGS.full and not FLAGS["config"].present:
        config_path = os.path.join("experiments", "configs", "faust_paper.py")
    workdir = FLAGS.workdir or os.path.join("runs", "faust_paper" if FLAGS.full else "faust_cpu")
    ds = ShapeDataset(FLAGS.data_root)
    all_pairs = ds.pairs("test")
    pairs = subset(all_pairs, FLAGS.max_pairs if FLAGS.max_pairs > 0 else -1)
    p_pairs = subset(pairs, FLAGS.pyfm_pairs)
    b_pairs = subset(pairs, FLAGS.baseline_pairs)
    if b_pairs and p_pairs:  # the axiomatic rows also cover the pyFM pairs, so that table compares like with like
        keep = set(b_pairs) | set(p_pairs)
        b_pairs = [p for p in pairs if p in keep]
    pyfm_note = None
    if p_pairs:
        try:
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

    rows, curves, timing = {}, {}, {}
    training = {"workdir": workdir, "skipped": True}
    learned = None
    if FLAGS.learned:
        training = ensure_trained(workdir, config_path)
        t0 = time.time()
        learned = evaluate_learned(workdir, training["step"], ds, pairs)
        timing["learned_eval_s"] = float(learned.get("wall_time_s", time.time() - t0))
        rows[LEARNED] = dict(learned_row(learned), source="measured", n_pairs=len(pairs),
                             checkpoint_step=training["step"])
        lm = learned["_landmark_errors"]
        curves[LEARNED] = {f"{k}_{s}": v for s, d in lm.items() for k, v in d.items()}

    n_template = len(ds.landmarks(all_pairs[0][0]))
    b_lm_rows = landmark_subset(n_template, FLAGS.baseline_landmarks)  # the same draw as robustness.py's
    lm_key = {} if b_lm_rows.all() else {"landmarks": FLAGS.baseline_landmarks}  # all rows: the earlier cache key
    cfg = AxiomaticConfig()
    if FLAGS.w_orient is not None:
        cfg = dataclasses.replace(cfg, w_orient=FLAGS.w_orient)
    cache_root = os.path.join(workdir, "reproduce",
                              f"baselines_{_key({'cfg': cfg.to_dict(), 'geo': FLAGS.geodesics, 'root': ds.root, 'v': 1, **lm_key})}")
    cache = None
    if b_pairs or p_pairs:
        cache, prep_times, keys = run_baselines(ds, geo_of, b_pairs, p_pairs, cfg, cache_root, b_lm_rows)
        b_rows, b_curves = baseline_rows(cache, b_pairs, p_pairs)
        rows.update(b_rows)
        curves.update(b_curves)
        timing.update(timing_summary(cache, prep_times, keys))

    def on_subset(plist):
        """Every measured row restricted to the pairs ``plist`` (and their source shapes for self-symmetry)."""
        sub_rows, _ = baseline_rows(cache, b_pairs, p_pairs, restrict=set(plist))
        out = {k: {c: v.get(c) for c in COLUMNS} for k, v in sub_rows.items()}
        if learned is None:
            return out
        srcs, keep = {a for a, _ in plist}, set(plist)
        z, r = learned["zoomout"], learned["raw"]

        def mean_of(records, kind, use):
            vals = [p[kind] for p in records if use(p)]
            return float(np.mean(vals)) if vals else None

        in_sub = lambda p: (p["source"], p["target"]) in keep  # noqa: E731
        return {LEARNED: {
            "direct_raw": mean_of(r["per_pair"], "direct", in_sub),
            "direct_zoomout": mean_of(z["per_pair"], "direct", in_sub),
            "symmetric_zoomout": mean_of(z["per_pair"], "symmetric", in_sub),
            "self_symmetry_zoomout": mean_of(z["per_shape"], "self_symmetry", lambda p: p["shape"] in srcs),
        }, **out}

    on_pyfm = on_subset(p_pairs) if p_pairs and cache is not None else None
    on_baseline = (on_subset(b_pairs) if b_pairs and cache is not None and learned is not None
                   and len(b_pairs) < len(pairs) else None)

    for name, row in PAPER_ROWS.items():
        rows[name] = {**{c: row.get(c) for c in COLUMNS}, "source": "paper", "n_pairs": 380, "note": row["note"]}

    target_met = {}
    if LEARNED in rows:
        for c in COLUMNS:
            v = rows[LEARNED][c]
            target_met[c] = None if v is None else bool(v <= TARGETS[c])

    os.makedirs(FLAGS.out_dir, exist_ok=True)
    figures = plot_curves(curves, FLAGS.out_dir, FLAGS.out_name, {k: v.get("n_pairs") for k, v in rows.items()})
    result = {
        "benchmark": "reproduce_faust",
        "command": " ".join(["python"] + sys.argv),
        "started": started,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "wall_s": time.time() - t_start,
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(), "jax_version": jax.__version__,
                    "jax_backend": jax.default_backend(), "devices": [str(d) for d in jax.devices()]},
        "data_root": ds.root,
        "geodesics": FLAGS.geodesics if FLAGS.geodesics == "exact" else "dijkstra (APPROXIMATE)",
        "training": training,
        "config": config_path,
        "pairs": {"test_total": len(all_pairs), "learned": len(pairs) if FLAGS.learned else 0,
                  "baselines": len(b_pairs), "pyfm": len(p_pairs),
                  "pyfm_subset": [list(p) for p in p_pairs],
                  "baseline_subset": [list(p) for p in b_pairs] if len(b_pairs) < len(pairs) else "all evaluated pairs",
                  "learned_subset": [list(p) for p in pairs] if len(pairs) < len(all_pairs) else "all 380"},
        "rows": rows,
        "targets": TARGETS,
        "target_met": target_met,
        "on_pyfm_subset": on_pyfm,
        "on_baseline_subset": on_baseline,
        "baseline_landmarks": int(b_lm_rows.sum()),
        "pyfm_note": pyfm_note,
        "timing": timing,
        "baseline_config": cfg.to_dict(),
        "baseline_cache": cache_root if cache is not None else None,
        "figures": figures,
    }
    result["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S")
    result["wall_s"] = time.time() - t_start
    # A resumed run's wall time covers only this invocation: add up what every part cost when it ran.
    result["compute_s_total"] = float(
        _train_s(training) + timing.get("learned_eval_s", 0.0)
        + sum(v["total_s"] + v.get("score_total_s", 0.0) for v in timing.values() if isinstance(v, dict) and "total_s" in v))
    json_path = os.path.join(FLAGS.out_dir, f"{FLAGS.out_name}.json")
    _atomic_json(json_path, result)
    from dfmjax.cache import atomic_write_text

    atomic_write_text(os.path.join(FLAGS.out_dir, f"{FLAGS.out_name}.md"), markdown(result))
    print(markdown(result))
    log(f"wrote {json_path}, {FLAGS.out_name}.md and {len(figures)} figures in {FLAGS.out_dir}")


if __name__ == "__main__":
    cli.run(main)
