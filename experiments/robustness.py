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
   (dfmjax.perturb_dataset.masked_ground_truth), among --max_landmarks
   template rows (a fixed random subset, 300 of TOSCA's 5000 by default: an
   exact geodesic row costs ~0.07 s here, and every target shape needs its own;
   --geodesic_cutoff 0 computes exactly those rows and no local matrix). Each pair's result is appended
   to <workdir>/eval/<tag>.jsonl (tag: checkpoint step, settings and a hash of
   the scoring code), so an interrupted evaluation resumes where it stopped.
5. Outputs: --out_json (all figures, per kind and per kind x level, wall times,
   the command), --out_md (the table beside the paper's four numbers: clean
   1.83 direct / 2.55 symmetric; perturbed 4.56 / 2.75) and --out_png (colour
   transfer from one test source to a clean horse and its perturbed copies at
   --fig_level, hole rims drawn in black; the paper's Figure 13 style).

Every run writes the outputs again from the cache; a finished run re-writes
them in seconds.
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
PAPER = {"clean": {"direct": 1.83, "symmetric": 2.55}, "perturbed": {"direct": 4.56, "symmetric": 2.75}}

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


def _common_rows(ds, names):
    """Landmark rows real (mask 1 in .vts AND .sym.vts) on every shape of ``names``: ``(L,) bool``."""
    import numpy as np

    from dfmjax.perturb_dataset import landmark_masks

    keep = None
    for n in names:
        mv, ms = landmark_masks(ds, n)
        k = mv & ms
        keep = k if keep is None else keep & k
    return keep if keep is not None else np.zeros(0, bool)


def _training_bank(ds, names, model):
    """The training bank with ground-truth landmark eigenvectors on the rows kept by all shapes."""
    import numpy as np

    from dfmjax.batching import ShapeBank, basis_size, build_bank
    from dfmjax.errors import DfmError

    rows = _common_rows(ds, names)
    if rows.sum() < 3 * model.k:
        raise DfmError(f"only {int(rows.sum())} landmark rows are kept on every training shape; "
                       f"need at least {3 * model.k} for the ground-truth maps (use fewer hole kinds/levels)")
    bank = build_bank(ds, names, model, with_gt=False)
    kb = basis_size(model)
    lm = np.stack([ds.basis(n, kb).evecs[ds.landmarks(n)[rows], : model.k] for n in names]).astype(np.float32)
    sym = np.stack([ds.basis(n, kb).evecs[ds.sym_landmarks(n)[rows], : model.k] for n in names]).astype(np.float32)
    return ShapeBank(bank.names, bank.records, bank.sizes, lm, sym), int(rows.sum())


def _train(cfg, workdir, ds):
    """Train (or resume, or skip when finished); returns (params, step, train_gt_rows, wall_s)."""
    from dfmjax.errors import DfmError
    from dfmjax.train import check_workdir, load_params, train

    t0 = time.time()
    check_workdir(workdir, cfg)
    step = None
    try:
        _, params, step = load_params(workdir)
    except DfmError:
        pass
    names = ds.split("train")
    rows = int(_common_rows(ds, names).sum())
    if step is None or step < cfg.steps:
        bank, rows = _training_bank(ds, names, cfg.model)
        print(f"[train] {len(names)} training shapes, {rows} ground-truth landmark rows kept on all of them, "
              f"{cfg.steps} steps in {workdir}", flush=True)
        train(cfg, workdir, ckpt_every=FLAGS.ckpt_every, log_every=FLAGS.log_every, watchdog_s=FLAGS.watchdog,
              bank=bank, val_fn=None)
        _, params, step = load_params(workdir)
    else:
        print(f"[train] finished run found in {workdir} (step {step})", flush=True)
    return params, step, rows, time.time() - t0


# ---------------------------------------------------------------------------------------- evaluation


def _pairs(ds):
    """Clean test horses (sources) and the (source, target, group) pairs to score."""
    from dfmjax.perturb_dataset import parse_name

    test = ds.split("test")
    clean_test = [n for n in test if parse_name(n)[1] is None]
    sources = clean_test[: FLAGS.max_sources] if FLAGS.max_sources else clean_test
    pairs = []
    for s in sources:
        for t in clean_test:
            if t != s:
                pairs.append((s, t, "clean"))
        for t in test:
            base, kind, _ = parse_name(t)
            if kind is None or (base == s and not FLAGS.same_base_pairs):
                continue
            if FLAGS.targets == "test_horses" and base not in clean_test:
                continue
            pairs.append((s, t, "perturbed"))
    return sources, pairs


def _read_jsonl(path):
    out = {}
    if os.path.isfile(path):
        with open(path) as f:
            for ln in f:
                try:
                    rec = json.loads(ln)
                except ValueError:  # a line cut by an interruption
                    continue
                out[(rec["source"], rec["target"])] = rec
    return out


def _code_key():
    """A hash of the code that turns a checkpoint into scores (so cached pair results go stale with it)."""
    import hashlib

    import dfmjax

    h = hashlib.sha256()
    pkg = os.path.dirname(os.path.abspath(dfmjax.__file__))
    for m in ("inference", "fmaps", "pointmaps", "zoomout", "geodesic", "metrics", "perturb_dataset", "model"):
        with open(os.path.join(pkg, m + ".py"), "rb") as f:
            h.update(f.read())
    return h.hexdigest()[:16]


def _evaluate(matcher, ds, pairs, cache_path, keep=(), rows=None):
    """Score every (source, target) pair not yet in ``cache_path``; returns all records (in ``pairs`` order)."""
    from tqdm import tqdm

    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.perturb_dataset import masked_landmark_errors, parse_name

    done = _read_jsonl(cache_path)
    todo = [p for p in pairs if (p[0], p[1]) not in done]
    refine = FLAGS.k_refine > matcher.model.k
    by_target = {}
    for s, t, group in todo:
        by_target.setdefault(t, []).append((s, group))
    prepared = {}

    def prep(n):
        if n not in prepared:
            p = matcher.prepare(ds.mesh(n))
            prepared[n] = (p, matcher.descriptors(p))
        return prepared[n]

    os.makedirs(os.path.dirname(cache_path), exist_ok=True)
    bar = tqdm(total=len(todo), desc="pairs", file=sys.stderr, disable=not todo)
    with open(cache_path, "a") as out:
        for t, items in by_target.items():
            t_target = time.time()  # the target's preparation counts in its first pair's time_s
            geo = GeodesicDistances(ds.mesh(t), mode=FLAGS.geodesics, cutoff=FLAGS.geodesic_cutoff,
                                    workers=FLAGS.workers)
            pt, dt = prep(t)
            for i, (s, group) in enumerate(items):
                t0 = t_target if i == 0 else time.time()
                ps, dsrc = prep(s)
                r = matcher.match_prepared(ps, pt, which=("direct_ab", "symmetric_ab"), refine=refine,
                                           desc_a=dsrc, desc_b=dt)
                t_match = time.time()
                base, kind, level = parse_name(t)
                rec = dict(source=s, target=t, group=group, base=base, kind=kind or "clean", level=level)
                for stage, maps in (("raw", r.raw), ("zoomout", r.refined)):
                    if stage == "zoomout" and not refine:
                        continue
                    rec[stage] = {}
                    for gt_kind, w in (("direct", "direct_ab"), ("symmetric", "symmetric_ab")):
                        e = masked_landmark_errors(maps[w], ds, s, t, gt_kind, geo, rows)
                        rec[stage][gt_kind] = float(100 * e.mean()) if len(e) else None
                        rec[f"n_{gt_kind}"] = int(len(e))
                rec["time_s"] = time.time() - t0
                rec["match_s"], rec["score_s"] = t_match - t0, time.time() - t_match
                out.write(json.dumps(rec) + "\n")
                out.flush()
                done[(s, t)] = rec
                bar.update(1)
            if t not in keep:
                prepared.pop(t, None)  # keep the sources only: other targets are used once
            del geo
    bar.close()
    return [done[(s, t)] for s, t, _ in pairs]


def _mean(recs, stage, kind):
    import numpy as np

    vals = [r[stage][kind] for r in recs if stage in r and r[stage].get(kind) is not None]
    return float(np.mean(vals)) if vals else None


def _summary(recs, stages):
    out = {"n_pairs": len(recs)}
    for st in stages:
        out[st] = {k: _mean(recs, st, k) for k in ("direct", "symmetric")}
    return out


def _aggregate(recs, stages, kinds, levels):
    clean = [r for r in recs if r["group"] == "clean"]
    pert = [r for r in recs if r["group"] == "perturbed"]
    res = {"clean": _summary(clean, stages), "perturbed": _summary(pert, stages), "per_kind": {},
           "per_kind_level": {}}
    res["per_target_horse"] = {
        b: {"clean": _summary([r for r in clean if r["base"] == b], stages),
            "perturbed": _summary([r for r in pert if r["base"] == b], stages)}
        for b in sorted({r["base"] for r in recs})}
    for k in kinds:
        rk = [r for r in pert if r["kind"] == k]
        res["per_kind"][k] = _summary(rk, stages)
        res["per_kind_level"][k] = {str(lv): _summary([r for r in rk if r["level"] == lv], stages) for lv in levels}
    return res


# ------------------------------------------------------------------------------------------- outputs


def _fmt(v):
    return "n/a" if v is None else f"{v:.2f}"


def _markdown(res, meta):
    st = meta["stages"]
    lines = [
        "# Robustness: TOSCA horses and perturbed copies (paper Section 3.6)",
        "",
        f"Command: `{meta['command']}`  ",
        f"Written {meta['timestamp']}; checkpoint step {meta['checkpoint_step']}; "
        f"{meta['geodesics']} geodesics; errors x100 (mean geodesic error / sqrt(target area)) over "
        f"{meta['scored_rows']} of the {meta['n_landmarks']} template landmark rows (a fixed random subset when "
        "fewer), each pair scored on those of them real on both shapes.",
        "",
        "| targets | pairs | direct raw | direct ZoomOut | symmetric raw | symmetric ZoomOut | paper direct | paper symmetric |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for g in ("clean", "perturbed"):
        r = res[g]
        z = r.get("zoomout", {"direct": None, "symmetric": None})
        lines.append(f"| {g} | {r['n_pairs']} | {_fmt(r['raw']['direct'])} | {_fmt(z['direct'])} | "
                     f"{_fmt(r['raw']['symmetric'])} | {_fmt(z['symmetric'])} | {PAPER[g]['direct']} | "
                     f"{PAPER[g]['symmetric']} |")
    lines += ["", "## Per perturbation kind (all generated test levels)", "",
              "| kind | pairs | direct raw | direct ZoomOut | symmetric raw | symmetric ZoomOut |", "|---|---|---|---|---|---|"]
    for k, r in res["per_kind"].items():
        z = r.get("zoomout", {"direct": None, "symmetric": None})
        lines.append(f"| {k} | {r['n_pairs']} | {_fmt(r['raw']['direct'])} | {_fmt(z['direct'])} | "
                     f"{_fmt(r['raw']['symmetric'])} | {_fmt(z['symmetric'])} |")
    best = "zoomout" if "zoomout" in st else "raw"
    lines += ["", f"## Per target horse ({best}, direct / symmetric; a target's pose matters more than its "
              "perturbation)", "", "| target horse | clean pairs | clean | perturbed pairs | perturbed |",
              "|---|---|---|---|---|"]
    for b, r in res.get("per_target_horse", {}).items():
        c, p = r["clean"], r["perturbed"]
        cell = lambda x: "–" if not x["n_pairs"] else f"{_fmt(x[best]['direct'])} / {_fmt(x[best]['symmetric'])}"  # noqa: E731
        lines.append(f"| {b} | {c['n_pairs']} | {cell(c)} | {p['n_pairs']} | {cell(p)} |")
    levels = meta["levels"]
    lines += ["", f"## Per kind and level ({best}, direct / symmetric)", "",
              "| kind | " + " | ".join(f"level {lv}" for lv in levels) + " |",
              "|---|" + "---|" * len(levels)]
    for k, byl in res["per_kind_level"].items():
        cells = []
        for lv in levels:
            r = byl[str(lv)]
            cells.append("–" if not r["n_pairs"] else f"{_fmt(r[best]['direct'])} / {_fmt(r[best]['symmetric'])}")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    w = meta["wall_time_s"]
    lines += ["", "## Wall time", "",
              f"This invocation: {w['total']:.0f} s (data {w['data']:.0f} s, training {w['train']:.0f} s, "
              f"evaluation {w['eval']:.0f} s, figure {w['figure']:.0f} s). Training as logged in history.jsonl: "
              f"{_fmt(meta['train_history_wall_s'])} s; evaluation time summed over all cached pairs: "
              f"{meta['eval_pair_seconds_total']:.0f} s. Machine: {meta['machine']}.",
              "", "## Setting and why numbers differ from the paper's", "",
              f"- Training: {meta['n_train_shapes']} shapes ({', '.join(meta['train_horses'])} clean + levels "
              f"{[lv for lv in meta['train_levels'] if lv in meta['levels']]} of {', '.join(meta['kinds'])}), {meta['steps']} steps of {meta['batch_pairs']} pairs, backbone "
              f"{meta['backbone']} (the paper: KPConv, 10,000 steps, on a GPU). Ground-truth maps of training pairs use "
              f"the {meta['train_gt_rows']} of {meta['n_landmarks']} landmark rows kept on every training shape.",
              f"- Test: {meta['n_test_shapes']} shapes; sources: {', '.join(meta['sources'])}; perturbed targets: "
              f"{meta['targets']} (same-base pairs {'included' if meta['same_base_pairs'] else 'excluded'}).",
              "- Perturbations are dfmjax.perturb's SHREC'10-style generators (7 kinds; the 8th SHREC'10 class, "
              "isometry, is what the clean TOSCA horses are), not SHREC'10's own shapes (not reachable here); "
              "their strengths are our own scale, so levels are not numerically the paper's.",
              "- The paper's perturbed set is 5 levels x 8 classes of one horse; ours spans every horse. The paper "
              "does not say whether its four numbers are refined; both are shown here.",
              f"- Rejected perturbations (no valid mesh): {meta['n_rejected']}.",
              "", f"Figure: `{meta['figure']}` (colour transfer, hole rims in black)." if meta["figure"] else ""]
    return "\n".join(lines) + "\n"


def _render(ax, mesh, colors, title, edges=None):
    import numpy as np
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    v, f = mesh.vertices, mesh.faces
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    light = np.array([1.0, -0.4, 0.6]) / np.linalg.norm([1.0, -0.4, 0.6])
    shade = 0.45 + 0.55 * np.abs(n @ light)
    fc = np.clip(colors[f].mean(axis=1) * shade[:, None], 0, 1)
    ax.computed_zorder = False
    ax.add_collection3d(Poly3DCollection(v[f], facecolors=fc, edgecolors="none", zorder=1))
    if edges is not None and len(edges):
        ax.add_collection3d(Line3DCollection(v[edges], colors="k", linewidths=1.0, zorder=5))
    mid, r = (v.max(0) + v.min(0)) / 2, (v.max(0) - v.min(0))[1:].max() / 2  # y, z: the visible plane
    ax.set_xlim(mid[0] - r, mid[0] + r)
    ax.set_ylim(mid[1] - r, mid[1] + r)
    ax.set_zlim(mid[2] - r, mid[2] + r)
    ax.view_init(elev=8, azim=0)  # TOSCA: z up, y along the body, x left-right: a side view
    ax.set_box_aspect((1, 1, 1), zoom=1.35)
    ax.set_axis_off()
    ax.set_title(title, fontsize=8)


def _figure(matcher, ds, source, targets, path):
    """Source coloured by its coordinates; each target coloured through the direct (top row) and the
    symmetric (bottom row) maps target -> source (ZoomOut-refined when enabled); hole rims black."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dfmjax.cache import atomic_write_bytes
    from dfmjax.perturb import boundary_edges
    from dfmjax.viz import vertex_colors

    refine = FLAGS.k_refine > matcher.model.k
    ms = ds.mesh(source)
    cs = vertex_colors(ms.vertices)
    ps = matcher.prepare(ms)
    cols = len(targets) + 1
    fig = plt.figure(figsize=(2.3 * cols, 5.0))
    for row, title in ((0, "direct"), (1, "symmetric")):
        ax = fig.add_subplot(2, cols, row * cols + 1, projection="3d")
        _render(ax, ms, cs, f"source {source}" if row == 0 else f"{title} maps:\nsource colours")
    for j, t in enumerate(targets):
        mt = ds.mesh(t)
        r = matcher.match_prepared(ps, matcher.prepare(mt), which=("direct_ba", "symmetric_ba"), refine=refine)
        maps = r.refined if refine else r.raw
        edges = boundary_edges(mt)
        for row, w in ((0, "direct_ba"), (1, "symmetric_ba")):
            ax = fig.add_subplot(2, cols, row * cols + j + 2, projection="3d")
            _render(ax, mt, cs[maps[w]], t.replace("__", "\n") + f" ({w.split('_')[0]})", edges)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.92, wspace=0, hspace=0.12)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


# ---------------------------------------------------------------------------------------------- main


def main(argv):
    import platform

    import numpy as np

    from dfmjax import cache
    from dfmjax.cache import atomic_write_text, content_key
    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.errors import DfmError
    from dfmjax.inference import Matcher
    from dfmjax.perturb_dataset import parse_name, perturbed_name, read_manifest, write_perturbed_dataset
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
    sources, pairs = _pairs(ds)
    if not pairs:
        raise DfmError("no evaluation pairs: need two clean test horses, or perturbed test shapes of another "
                       "horse (or --same_base_pairs)")
    matcher = Matcher(cfg.model, params, k_refine=FLAGS.k_refine, zoomout_step=FLAGS.zoomout_step)
    tag = content_key(np.zeros(0), step=int(step), train=cfg.identity(), k_refine=FLAGS.k_refine,
                      zoomout_step=FLAGS.zoomout_step, geodesics=FLAGS.geodesics, data=manifest["params"],
                      max_landmarks=FLAGS.max_landmarks, code=_code_key())[:16]
    rows = landmark_subset(len(ds.landmarks(sources[0])), FLAGS.max_landmarks, FLAGS.seed)
    cache_path = os.path.join(workdir, "eval", f"{tag}.jsonl")
    print(f"[eval] {len(pairs)} pairs from {len(sources)} source(s); per-pair cache {cache_path}", flush=True)
    recs = _evaluate(matcher, ds, pairs, cache_path, keep=set(sources), rows=rows)
    wall["eval"] = time.time() - t0
    stages = ["raw"] + (["zoomout"] if FLAGS.k_refine > cfg.model.k else [])
    res = _aggregate(recs, stages, kinds, levels)

    # 4. figure: first source, a clean horse (another test horse when there is one) and its copies
    t0 = time.time()
    fig_path = None
    if FLAGS.out_png:
        clean_targets = [t for s, t, g in pairs if s == sources[0] and g == "clean"]
        base = clean_targets[0] if clean_targets else next(parse_name(t)[0] for s, t, g in pairs if s == sources[0])
        lv = FLAGS.fig_level if FLAGS.fig_level in levels else levels[-1]
        targets = ([base] if base in ds.names else []) + [
            perturbed_name(base, k, lv) for k in kinds if perturbed_name(base, k, lv) in ds.names]
        fig_path = _figure(matcher, ds, sources[0], targets, FLAGS.out_png)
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
    out = dict(paper=PAPER, results=res, meta=meta, per_pair=recs)
    if FLAGS.out_json:
        atomic_write_text(FLAGS.out_json, json.dumps(out, indent=1))
    md = _markdown(res, meta)
    if FLAGS.out_md:
        atomic_write_text(FLAGS.out_md, md)
    for g in ("clean", "perturbed"):
        r = res[g]
        best = stages[-1]
        print(f"{g:9s} ({r['n_pairs']} pairs)  direct {_fmt(r[best]['direct'])}  symmetric "
              f"{_fmt(r[best]['symmetric'])}  [{best}]   paper: {PAPER[g]['direct']} / {PAPER[g]['symmetric']}")
    print(f"wrote {', '.join(p for p in (FLAGS.out_json, FLAGS.out_md, fig_path) if p)}  "
          f"(this run {wall['total']:.0f} s)")


if __name__ == "__main__":
    cli.run(main)
