"""The robustness experiment's library part (the paper's Section 3.6; docs/method.md §4).

``experiments/robustness.py`` only orchestrates: it writes the perturbed dataset
(:mod:`dfmjax.perturb_dataset`), trains on :func:`training_bank`, scores the
pairs of :func:`robustness_pairs` with :func:`score_pairs` (a JSON-lines cache of
per-pair records, so an interrupted run resumes), aggregates them with
:func:`robustness_aggregate`, renders :func:`robustness_markdown` and draws
:func:`colour_transfer_figure`. ``benchmarks/reproduce.py --from_committed``
re-renders the table from the committed per-pair records alone.
"""

from __future__ import annotations

import io
import json
import os
import sys
import time
from typing import Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from dfmjax.batching import ShapeBank, basis_size, build_bank
from dfmjax.cache import atomic_write_bytes, read_json_lines
from dfmjax.errors import DfmError
from dfmjax.geodesic import GeodesicDistances
from dfmjax.mesh import face_normals
from dfmjax.perturb import boundary_edges
from dfmjax.perturb_dataset import landmark_masks, masked_landmark_errors, parse_name
from dfmjax.reporting import markdown_table
from dfmjax.viz import vertex_colors

__all__ = ["ROBUSTNESS_PAPER", "common_rows", "training_bank", "robustness_pairs", "read_jsonl", "score_pairs",
           "robustness_aggregate", "robustness_markdown", "colour_transfer_figure"]


def _fmt2(v: Optional[float]) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def common_rows(ds, names):
    """Landmark rows real (mask 1 in .vts AND .sym.vts) on every shape of ``names``: ``(L,) bool``."""
    keep = None
    for n in names:
        mv, ms = landmark_masks(ds, n)
        k = mv & ms
        keep = k if keep is None else keep & k
    return keep if keep is not None else np.zeros(0, bool)


def training_bank(ds, names, model):
    """The training bank with ground-truth landmark eigenvectors on the rows kept by all shapes."""
    rows = common_rows(ds, names)
    if rows.sum() < 3 * model.k:
        raise DfmError(f"only {int(rows.sum())} landmark rows are kept on every training shape; "
                       f"need at least {3 * model.k} for the ground-truth maps (use fewer hole kinds/levels)")
    bank = build_bank(ds, names, model, with_gt=False)
    kb = basis_size(model)
    lm = np.stack([ds.basis(n, kb).evecs[ds.landmarks(n)[rows], : model.k] for n in names]).astype(np.float32)
    sym = np.stack([ds.basis(n, kb).evecs[ds.sym_landmarks(n)[rows], : model.k] for n in names]).astype(np.float32)
    return ShapeBank(bank.names, bank.records, bank.sizes, lm, sym), int(rows.sum())



def robustness_pairs(ds, max_sources: int = 0, targets: str = "all_test", same_base_pairs: bool = False):
    """Clean test horses (sources) and the ``(source, target, group)`` pairs to score.

    ``group`` is ``"clean"`` (another clean test horse) or ``"perturbed"`` (a perturbed test
    shape whose base horse is not the source, unless ``same_base_pairs``; with
    ``targets="test_horses"`` only copies of the clean test horses). ``max_sources``: use
    the first N clean test horses as sources (0: all).
    """
    test = ds.split("test")
    clean_test = [n for n in test if parse_name(n)[1] is None]
    sources = clean_test[:max_sources] if max_sources else clean_test
    pairs = []
    for s in sources:
        for t in clean_test:
            if t != s:
                pairs.append((s, t, "clean"))
        for t in test:
            base, kind, _ = parse_name(t)
            if kind is None or (base == s and not same_base_pairs):
                continue
            if targets == "test_horses" and base not in clean_test:
                continue
            pairs.append((s, t, "perturbed"))
    return sources, pairs


def read_jsonl(path: str) -> Dict[Tuple[str, str], Dict]:
    """The per-pair records of a JSON-lines cache, by ``(source, target)`` (a line cut by a kill is skipped)."""
    return {(rec["source"], rec["target"]): rec for rec in read_json_lines(path)}


def score_pairs(matcher, ds, pairs, cache_path: str, keep=(), rows=None, k_refine: int = 100,
                geodesics: str = "exact", geodesic_cutoff: float = 0.0, workers: int = 1, progress: bool = True):
    """Score every ``(source, target, group)`` pair not yet in the JSON-lines cache ``cache_path``
    (appending one record a pair as it is scored, so an interrupted run resumes); returns
    every pair's record, in ``pairs`` order.

    A record: names, group, the target's base horse, perturbation kind and level, and per
    stage (``raw``, and ``zoomout`` when ``k_refine`` exceeds the model's ``k``) the
    direct and symmetric errors x100 on the landmark rows real on both shapes (and in
    ``rows``), with timings. ``keep``: shapes whose preparation is kept for reuse (the
    sources); ``cache_path``'s name should key everything that determines a record.
    """
    from tqdm import tqdm

    done = read_jsonl(cache_path)
    todo = [p for p in pairs if (p[0], p[1]) not in done]
    refine = k_refine > matcher.model.k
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
    bar = tqdm(total=len(todo), desc="pairs", file=sys.stderr, disable=not (todo and progress))
    with open(cache_path, "a") as out:
        for t, items in by_target.items():
            t_target = time.time()  # the target's preparation counts in its first pair's time_s
            geo = GeodesicDistances(ds.mesh(t), mode=geodesics, cutoff=geodesic_cutoff, workers=workers)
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



ROBUSTNESS_PAPER = {"clean": {"direct": 1.83, "symmetric": 2.55}, "perturbed": {"direct": 4.56, "symmetric": 2.75}}


def _stage_mean(recs, stage, kind):
    vals = [r[stage][kind] for r in recs if stage in r and r[stage].get(kind) is not None]
    return float(np.mean(vals)) if vals else None


def _summary(recs, stages):
    out = {"n_pairs": len(recs)}
    for st in stages:
        out[st] = {k: _stage_mean(recs, st, k) for k in ("direct", "symmetric")}
    return out


def robustness_aggregate(recs: Sequence[Mapping], stages: Sequence[str], kinds: Sequence[str],
                         levels: Sequence[int]) -> Dict:
    """Means over per-pair robustness records (``group`` clean/perturbed, ``base``, ``kind``,
    ``level``, and per stage ``{"direct", "symmetric"}`` x100): clean, perturbed, per target
    horse, per kind and per kind x level."""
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


def robustness_markdown(res: Dict, meta: Dict) -> str:
    """The robustness tables (``robustness.md``) from :func:`robustness_aggregate`'s result and the run's meta."""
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
    ]

    def stages(r):  # raw and ZoomOut cells of a summary, direct then symmetric
        z = r.get("zoomout", {"direct": None, "symmetric": None})
        return [_fmt2(r["raw"]["direct"]), _fmt2(z["direct"]), _fmt2(r["raw"]["symmetric"]), _fmt2(z["symmetric"])]

    cols = ["direct raw", "direct ZoomOut", "symmetric raw", "symmetric ZoomOut"]
    head = ["targets", "pairs"] + cols + ["paper direct", "paper symmetric"]
    lines.append(markdown_table(head, [[g, res[g]["n_pairs"], *stages(res[g]), ROBUSTNESS_PAPER[g]["direct"],
                                        ROBUSTNESS_PAPER[g]["symmetric"]] for g in ("clean", "perturbed")],
                                "l" * len(head)))
    lines += ["", "## Per perturbation kind (all generated test levels)", "",
              markdown_table(["kind", "pairs"] + cols, [[k, r["n_pairs"], *stages(r)] for k, r in res["per_kind"].items()],
                             "l" * (2 + len(cols)))]
    best = "zoomout" if "zoomout" in st else "raw"

    def cell(x):  # direct / symmetric of the best stage
        return "–" if not x["n_pairs"] else f"{_fmt2(x[best]['direct'])} / {_fmt2(x[best]['symmetric'])}"

    lines += ["", f"## Per target horse ({best}, direct / symmetric; a target's pose matters more than its "
              "perturbation)", "",
              markdown_table(["target horse", "clean pairs", "clean", "perturbed pairs", "perturbed"],
                             [[b, r["clean"]["n_pairs"], cell(r["clean"]), r["perturbed"]["n_pairs"], cell(r["perturbed"])]
                              for b, r in res.get("per_target_horse", {}).items()], "lllll")]
    levels = meta["levels"]
    lines += ["", f"## Per kind and level ({best}, direct / symmetric)", "",
              markdown_table(["kind"] + [f"level {lv}" for lv in levels],
                             [[k] + [cell(byl[str(lv)]) for lv in levels] for k, byl in res["per_kind_level"].items()],
                             "l" * (1 + len(levels)))]
    w = meta["wall_time_s"]
    lines += ["", "## Wall time", "",
              f"This invocation: {w['total']:.0f} s (data {w['data']:.0f} s, training {w['train']:.0f} s, "
              f"evaluation {w['eval']:.0f} s, figure {w['figure']:.0f} s). Training as logged in history.jsonl: "
              f"{_fmt2(meta['train_history_wall_s'])} s; evaluation time summed over all cached pairs: "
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
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    v, f = mesh.vertices, mesh.faces
    n = face_normals(v, f)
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


def colour_transfer_figure(matcher, ds, source: str, targets: Sequence[str], path: str, refine: bool = True) -> str:
    """Source coloured by its coordinates; each target coloured through the direct (top row) and the
    symmetric (bottom row) maps target -> source (ZoomOut-refined when enabled); hole rims black."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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

