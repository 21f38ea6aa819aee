"""Result tables from per-pair records: aggregation, "target met", Markdown, cache keys.

Every committed table of the project is a pure function of committed per-pair
records (docs/method.md §5); the benchmark and experiment scripts compute the
records and call this module to aggregate and render them, and
:mod:`dfmjax.rerender` (``benchmarks/reproduce.py --from_committed``) re-renders every
table from the committed records alone. Nothing here runs a model or computes a geodesic.
"""

from __future__ import annotations

import os
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from dfmjax.codekey import code_key  # noqa: F401 - re-exported (result caches of the scripts)

__all__ = [
    "code_key", "markdown_table", "mean", "subset", "COLUMNS", "TARGETS", "BEYOND_TARGETS", "PAPER_ROWS", "learned_row",
    "baseline_rows", "target_met", "target_summary", "reproduce_table", "reproduce_markdown",
]


def markdown_table(header: Sequence[str], rows: Sequence[Sequence], align: str = "") -> str:
    """A Markdown table: ``header`` cells, then one line per row (cells rendered with ``str``).

    ``align``: one character per column, ``l`` or ``r`` (default: the first column left, the
    others right)."""
    align = align or "l" + "r" * (len(header) - 1)
    if len(align) != len(header) or any(len(r) != len(header) for r in rows):
        raise ValueError(f"a table of {len(header)} columns needs that many cells in every row and alignment")
    rule = ["---:" if a == "r" else "---" for a in align]
    lines = ["| " + " | ".join(map(str, header)) + " |", "|" + "|".join(rule) + "|"]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(lines)


def mean(values: Iterable[Optional[float]]) -> Optional[float]:
    """The mean of the values that are not None (None when there are none)."""
    vals = [float(v) for v in values if v is not None]
    return float(np.mean(vals)) if vals else None


def subset(items: Sequence, n: int) -> list:
    """``n`` evenly spaced items of ``items`` (all when ``n < 0`` or ``n >= len``, none when 0)."""
    items = list(items)
    if n < 0 or n >= len(items):
        return items
    if n == 0:
        return []
    idx = np.unique(np.round(np.linspace(0, len(items) - 1, n)).astype(int))
    return [items[i] for i in idx]


def _fmt(v: Optional[float]) -> str:
    return "–" if v is None else f"{v:.2f}" if v < 10 else f"{v:.1f}"


NO_RECORD = "no per-pair record"

# ---------------------------------------------------------------------------------------------
# The FAUST_r reproduce table (benchmarks/reproduce.py)
# ---------------------------------------------------------------------------------------------

#: Paper numbers (x100, FAUST_r; docs/method.md §4). For refinement methods other than ZoomOut
#: the number sits in the column of the method's final (refined) map; see each row's note.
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
#: column -> (stage, kind) of an evaluation record
COLUMN_SOURCE = {"direct_raw": ("raw", "direct"), "direct_zoomout": ("zoomout", "direct"),
                 "symmetric_zoomout": ("zoomout", "symmetric"), "self_symmetry_zoomout": ("zoomout", "self_symmetry"),
                 "symmetric_raw": ("raw", "symmetric"), "self_symmetry_raw": ("raw", "self_symmetry")}
#: the feature read-out's columns (``evaluate.py --readout_feature_weight``: no refinement)
READOUT_SOURCE = {f"{k}_readout": ("readout", k) for k in ("direct", "symmetric", "self_symmetry")}
TARGETS = {c: PAPER_ROWS["Ours (paper)"][c] for c in COLUMNS}
#: Issue 14's targets beyond the paper (x100, all 380 test pairs).
BEYOND_TARGETS = {"direct_raw": 2.5, "direct_zoomout": 1.5, "symmetric_zoomout": 2.3, "self_symmetry_zoomout": 2.0}
COLUMN_LABELS = {"direct_raw": "direct raw", "direct_zoomout": "direct + ZO", "symmetric_zoomout": "symmetric + ZO",
                 "self_symmetry_zoomout": "self-symmetry + ZO"}

LEARNED = "Ours (dfmjax, learned)"
WKS_ZO = "ZoomOut from WKS (dfmjax)"
AXIOMATIC = "WKS + orientation term + ZoomOut (dfmjax, Ren et al. 2018)"
PYFM = "pyFM 1.3 WKS + orientation term + ZoomOut"
#: Legend labels of the curves.
SHORT = {LEARNED: "Ours", WKS_ZO: "WKS map", AXIOMATIC: "WKS + orientation", PYFM: "pyFM"}
#: baseline row -> (cache method of its pairs, cache method of its self-symmetry shapes, which pair list)
BASELINE_SPECS = {WKS_ZO: ("wks", None, "baselines"), AXIOMATIC: ("axiomatic", "axiomatic_self", "baselines"),
                  PYFM: ("pyfm", "pyfm_self", "pyfm")}


def learned_row(results: Sequence[Tuple[str, Mapping]], pairs: Optional[Iterable] = None,
                shapes: Optional[Iterable[str]] = None, columns: Mapping = COLUMN_SOURCE) -> Tuple[Dict, Dict]:
    """The learned model's row from evaluation records (the output of ``experiments/evaluate.py``).

    Args:
      results: ``(label, result)`` in order of preference; each column is the mean of the
        per-pair (per-shape, for self-symmetry) records of the first result holding that
        stage's records (and every requested pair).
      pairs: restrict to these ``(source, target)`` pairs (default: all records).
      shapes: restrict the self-symmetry to these shapes (default: all records).
      columns: ``{column: (stage, kind)}`` (default :data:`COLUMN_SOURCE`).

    Returns:
      ``(row, sources)``: ``row[column]`` a mean (x100) or None where no result has records;
      ``sources[column]`` the label it came from (or None), and ``row["n_pairs"]`` the
      number of pair records the direct columns average.
    """
    want = None if pairs is None else {tuple(p) for p in pairs}
    keep = None if shapes is None else set(shapes)
    row, sources = {}, {}
    n_pairs = None
    for col, (stage, kind) in columns.items():
        row[col], sources[col] = None, None
        for label, res in results:
            st = res.get(stage) or {}
            if kind == "self_symmetry":
                recs = st.get("per_shape")
                if recs is None or (keep is not None and not keep <= {r["shape"] for r in recs}):
                    continue
                vals = [r[kind] for r in recs if keep is None or r["shape"] in keep]
            else:
                recs = st.get("per_pair")
                if recs is None or (want is not None and not want <= {(r["source"], r["target"]) for r in recs}):
                    continue
                vals = [r[kind] for r in recs if want is None or (r["source"], r["target"]) in want]
                if n_pairs is None:
                    n_pairs = len(vals)
            row[col], sources[col] = mean(vals), label
            break
    row["n_pairs"] = n_pairs
    return row, sources


def item_name(a: str, b: Optional[str]) -> str:
    """The cache item of a pair (``"a__b"``) or of a shape's self-symmetry (``"a"``)."""
    return a if b is None else f"{a}__{b}"


def baseline_rows(items: Sequence[Mapping], pairs: Sequence, pyfm_pairs: Sequence,
                  restrict: Optional[Iterable] = None) -> Dict[str, Dict]:
    """Baseline rows: means of per-item records.

    Args:
      items: per-item records ``{"method", "item", "source", "target", "errors": {"<kind>_<stage>": x100}}``
        (``method`` one of the cache methods of :data:`BASELINE_SPECS`; ``item`` ``"a__b"`` for a
        pair, ``"a"`` for a self-symmetry shape).
      pairs, pyfm_pairs: the pairs the axiomatic rows and the pyFM row ran on.
      restrict: only these pairs (and their source shapes for self-symmetry); a row that did
        not run on every one of them is left out.
    """
    done = {(r["method"], r["item"]): r for r in items}
    lists = {"baselines": [tuple(p) for p in pairs], "pyfm": [tuple(p) for p in pyfm_pairs]}
    rows = {}
    for name, (method, self_method, which) in BASELINE_SPECS.items():
        plist = lists[which]
        if restrict is not None:
            keep = {tuple(p) for p in restrict}
            if not keep <= set(plist):
                continue
            plist = [p for p in plist if p in keep]
        if not plist:
            continue
        keys = [(method, item_name(a, b)) for a, b in plist]
        if self_method:
            keys += [(self_method, a) for a in sorted({a for a, _ in plist})]
        per: Dict[str, List[float]] = {}
        for key in keys:
            if key in done:
                for k, v in done[key]["errors"].items():
                    per.setdefault(k, []).append(v)
        row = {c: mean(per.get(c, [])) for c in COLUMNS + EXTRA_COLUMNS}
        row.update(source="measured", n_pairs=len(plist), n_shapes_self_symmetry=len(per.get("self_symmetry_zoomout", [])))
        rows[name] = row
    return rows


def target_met(row: Mapping, targets: Mapping = TARGETS) -> Dict[str, Optional[bool]]:
    """Per column: True when the measured mean is at most the paper's figure, False when above,
    None without a measurement (no tolerance: docs/method.md §5)."""
    return {c: None if row.get(c) is None else bool(row[c] <= targets[c]) for c in targets}


def target_summary(row: Mapping, met: Mapping, targets: Mapping = TARGETS) -> str:
    """``"k/n: direct raw no (+0.02), ..."`` over the columns with a measurement; the others
    are named as having no per-pair record."""
    measured = [c for c in targets if met.get(c) is not None]
    parts = [f"{COLUMN_LABELS[c]} {'yes' if met[c] else f'no (+{row[c] - targets[c]:.2f})'}" for c in measured]
    parts += [f"{COLUMN_LABELS[c]}: {NO_RECORD}" for c in targets if met.get(c) is None]
    return f"{sum(1 for c in measured if met[c])}/{len(measured)}: " + ", ".join(parts)


#: the ``--checkpoint`` of the record that is exactly what ``Matcher.pretrained().match`` returns:
#: :data:`dfmjax.pretrained.DEFAULT` (repeated, not imported, so that this module stays free of JAX;
#: ``tests/test_reporting.py`` keeps the two equal)
SHIPPED_DEFAULT = "faust"


def checkpoint_name(path: Optional[str]) -> Optional[str]:
    """A record's checkpoint as the repository names it: a registered name as is, a path from its
    ``benchmarks/`` or ``dfmjax/`` folder on (records written by absolute path)."""
    if not path or not os.path.isabs(path):
        return path
    parts = path.replace(os.sep, "/").split("/")
    for top in ("benchmarks", "dfmjax"):
        if top in parts:
            return "/".join(parts[parts.index(top):])
    return path


def convention_400(res: Mapping, self_pairs: Mapping) -> Dict[str, float]:
    """``direct_raw_400`` / ``direct_zoomout_400``: the direct means over the 380 ordered test pairs
    of ``res`` and the 20 self-pairs of ``self_pairs`` together (the convention of ULRSSM and its
    successors), both evaluation records of the same model and settings."""
    selfs = [(p["source"], p["target"]) for p in self_pairs["raw"]["per_pair"]]
    in_main = [p for p in res["raw"]["per_pair"] if p["source"] == p["target"]]
    if any(a != b for a, b in selfs) or in_main:
        raise ValueError("convention_400: the companion record must hold self-pairs only, the main record none")
    for key in ("checkpoint", "checkpoint_step", "refinement", "candidates"):
        x, y = res.get(key), self_pairs.get(key)
        if key == "checkpoint" and x and y:  # absolute or relative to the repository
            x, y = checkpoint_name(x), checkpoint_name(y)
        if x is not None and y is not None and x != y:
            raise ValueError(f"convention_400: the companion record's {key} ({y!r}) is not the main record's ({x!r})")
    out = {}
    for col, stage in (("direct_raw_400", "raw"), ("direct_zoomout_400", "zoomout")):
        if stage in res and stage in self_pairs:
            vals = [p["direct"] for p in res[stage]["per_pair"]] + [p["direct"] for p in self_pairs[stage]["per_pair"]]
            out[col] = float(np.mean(vals))
    out["n_pairs_400"] = len(res["raw"]["per_pair"]) + len(selfs)
    return out


def learned_400(learned: Sequence[Tuple[str, Mapping]]) -> Dict[str, float]:
    """The 400-pair columns (:func:`convention_400`) of a row made of several evaluation records
    (``(label, result)`` in order of preference): from the first that carries its companion as
    ``self_pairs``; empty if none does."""
    for _, res in learned:
        if res.get("self_pairs"):
            return convention_400(res, res["self_pairs"])
    return {}


def reproduce_table(learned: Sequence[Tuple[str, Mapping]], baseline_items: Optional[Sequence[Mapping]],
                    baseline_pairs: Sequence, pyfm_pairs: Sequence,
                    subsets: Optional[Mapping[str, Sequence]] = None,
                    extra_learned: Sequence[Tuple[str, str, Mapping]] = ()) -> Dict:
    """Every number of the reproduce table, from records.

    Args:
      learned: the learned model's evaluation records, ``(label, result)`` in order of
        preference (see :func:`learned_row`); empty: no learned row.
      baseline_items: the baselines' per-item records (:func:`baseline_rows`), or None when
        the run did not keep them (their rows then hold no numbers).
      baseline_pairs, pyfm_pairs: the pairs the axiomatic rows and the pyFM row ran on.
      subsets: ``{"on_baseline_subset": pairs, "on_pyfm_subset": pairs}``: the same-pairs
        tables to compute (each row restricted to those pairs and their source shapes).
      extra_learned: further learned models, ``(row name, label, result)`` each (e.g. the
        shipped WKS model and the unsupervised one: the ledger ``benchmarks/reproduce_rows.py``),
        rows after the committed checkpoint's, each with its own ``target_met_by_row`` entry.

    Returns:
      ``{"rows", "records", "target_met", <subset keys>}``: ``rows[name]`` the columns (None
      without records), ``records[name][column]`` where a measured cell came from.
    """
    rows, records = {}, {}
    if learned:
        row, src = learned_row(learned)
        row.update(source="measured")
        row.update(learned_400(learned))
        rows[LEARNED], records[LEARNED] = row, src
    for name, label, res in extra_learned:
        row, src = learned_row([(label, res)])
        row.update(source="measured", checkpoint=checkpoint_name(res.get("checkpoint")),
                   shipped=res.get("checkpoint") == SHIPPED_DEFAULT)
        if "readout" in res:
            row.update(learned_row([(label, res)], columns=READOUT_SOURCE)[0])
        if res.get("self_pairs"):
            row.update(convention_400(res, res["self_pairs"]))
        rows[name], records[name] = row, src
    b_rows = baseline_rows(baseline_items or [], baseline_pairs, pyfm_pairs)
    for name, row in b_rows.items():
        rows[name] = row
        records[name] = {c: ("records" if baseline_items is not None and row.get(c) is not None else None)
                         for c in COLUMNS}
    for name, p in PAPER_ROWS.items():
        rows[name] = {**{c: p.get(c) for c in COLUMNS}, "source": "paper", "n_pairs": 380, "note": p["note"]}
    out = {"rows": rows, "records": records,
           "target_met": target_met(rows[LEARNED]) if LEARNED in rows else {},
           "target_met_by_row": {n: target_met(rows[n]) for n in [LEARNED] + [e[0] for e in extra_learned]
                                 if n in rows}}
    for key, plist in (subsets or {}).items():
        plist = [tuple(p) for p in plist]
        sub = {}
        if learned:
            r, _ = learned_row(learned, pairs=plist, shapes={a for a, _ in plist})
            sub[LEARNED] = {c: r[c] for c in COLUMNS}
        for name, r in baseline_rows(baseline_items or [], baseline_pairs, pyfm_pairs, restrict=plist).items():
            sub[name] = {c: r.get(c) for c in COLUMNS}
        out[key] = sub
    return out


def _train_s(training: Mapping) -> float:
    """Training wall time: this invocation's, or the reused run's as its history logged it."""
    if training.get("reused"):
        return float(training.get("history_span_s") or 0.0)
    return float(training.get("train_wall_s", 0.0))


def _cell(value: Optional[float], summary_value: Optional[float]) -> str:
    """A measured cell: the value from records, else "no per-pair record" where the run had one."""
    if value is not None:
        return _fmt(value)
    return NO_RECORD if summary_value is not None else "–"


def _budget_text(summary: Mapping) -> str:
    """The budget sentence of ``reproduce_faust.md``: ``compute_s_total`` against 90 and 60 min, what the
    run recorded of the load (``load_average_1m``, else ``machine_note``; older runs shared the machine),
    and the whole command's run as one (``one_command_run``, with its own ``machine_note``) where the
    summary quotes it."""
    met = lambda d, m: "met" if d.get("compute_s_total", 0) <= m * 60 else "NOT met"  # noqa: E731
    la, oc = summary.get("load_average_1m"), summary.get("one_command_run")
    load = (f"load average {la['start']:.1f} at the start and {la['end']:.1f} at the end, the command's own "
            f"processes included") if la else summary.get("machine_note") or "the machine was shared while they ran"
    text = (f"CPU budgets (2-core machine, CPU config, all parts): 90 min (the reproduction issue) "
            f"{met(summary, 90)}, 60 min (issue 15) {met(summary, 60)} "
            f"({summary.get('compute_s_total', 0) / 60:.0f} min as the parts ran; {load}).")
    if not oc:
        return text
    return text + (f" The whole command run as one ({oc.get('machine_note', 'conditions not recorded')}): "
                   f"{oc['compute_s_total'] / 60:.0f} min ({met(oc, 60)} for 60 min; `{oc['path']}`, "
                   f"finished {oc['finished']}).")


def reproduce_markdown(summary: Mapping, table: Mapping, out_name: str = "reproduce_faust",
                       record_names: Optional[Mapping[str, str]] = None) -> str:
    """The reproduce table (``reproduce_faust.md``): numbers from :func:`reproduce_table`,
    run metadata and timings from the run's summary JSON."""
    rows = table["rows"]
    old_rows = summary.get("rows", {})
    record_names = record_names or {}
    lines = [
        f"# FAUST_r: direct, symmetric and self-symmetry errors (x100, {summary['geodesics']} geodesics)",
        "",
        f"Command: `{summary['command']}`  ",
        f"Run: {summary['started']} - {summary['finished']}, wall time {summary['wall_s'] / 60:.1f} min "
        f"(all parts, cached ones included, as they ran: {summary.get('compute_s_total', 0) / 60:.1f} min; "
        f"training {_train_s(summary['training']) / 60:.1f} min"
        f"{' when it ran (reused; first to last step in history.jsonl)' if summary['training'].get('reused') else ''}), "
        f"machine: {summary['machine']['platform']}, {summary['machine']['cpu_count']} CPUs, "
        f"jax {summary['machine']['jax_version']} on {summary['machine']['jax_backend']}.",
        "",
        _budget_text(summary),
        "",
        "Every number below is the mean of committed per-pair records (`python benchmarks/reproduce.py "
        "--from_committed` re-renders this file from them; docs/method.md §5). A cell reads "
        f"\"{NO_RECORD}\" where the run measured a value whose per-pair records are not in the repository.",
        "",
    ]
    br = summary.get("baseline_run")
    if br:  # the baseline rows were re-run on their own and merged (reproduce.py --merge_baselines)
        spent = br.get("compute_s_total") or 0.0  # that run's items as they ran (reproduce.py's sum)
        lines[4:4] = ["", f"Baseline rows: `{br['command']}` (finished {br['finished']}; {spent / 60:.0f} min of "
                      "maps and exact-geodesic scoring as the items ran), merged into this "
                      "summary by `reproduce.py --merge_baselines`; the learned rows come from their own record files."]
    body = []
    for name, row in rows.items():
        old = old_rows.get(name, {})
        if row["source"] == "paper":
            cells = [_fmt(row.get(c)) for c in COLUMNS]
            rec, target, pairs = "–", "–", "380"
        else:
            src = table["records"].get(name, {})
            labels = []
            for c in COLUMNS:
                lab = src.get(c)
                if lab is not None and lab not in labels:
                    labels.append(lab)
            rec = "; ".join(record_names.get(lab, lab) for lab in labels) if labels else NO_RECORD
            if labels and any(src.get(c) is None and old.get(c) is not None for c in COLUMNS):
                rec += f"; the rest: {NO_RECORD}"
            cells = []
            for c in COLUMNS:
                cell = _cell(row.get(c), old.get(c))
                learned = name in table.get("target_met_by_row", {LEARNED: None})
                if learned and row.get(c) is not None:
                    cell = f"**{cell}** (paper {_fmt(TARGETS[c])})"
                cells.append(cell)
            by_row = table.get("target_met_by_row", {LEARNED: table["target_met"]})
            target = target_summary(row, by_row[name]) if name in by_row else "–"
            pairs = row.get("n_pairs") or old.get("n_pairs") or "–"
        body.append([name, row["source"], pairs, rec, *cells, target])
    metrics = ["direct raw", "direct + ZoomOut", "symmetric + ZoomOut", "self-symmetry + ZoomOut"]  # COLUMNS' headers
    header = ["method", "source", "pairs", "per-pair records", *metrics, "target met?"]
    lines.append(markdown_table(header, body, "l" * len(header)))
    beyond = [(n, r) for n, r in rows.items() if n in table.get("target_met_by_row", {})]
    if beyond:
        lines += ["", "Issue 14's targets beyond the paper (" + ", ".join(
            f"{COLUMN_LABELS[c]} {BEYOND_TARGETS[c]}" for c in COLUMNS) + "), met or missed by how much:", ""]
        lines += [f"- {n}: {target_summary(r, target_met(r, BEYOND_TARGETS), BEYOND_TARGETS)}" for n, r in beyond]
    conv = [(n, r) for n, r in rows.items() if r.get("direct_raw_400") is not None]
    if conv:
        lines += ["", "The same rows counted as ULRSSM and its successors count (the 380 pairs and the 20 self-pairs "
                  "`tr_reg_080 -> tr_reg_080`, ..., each row's `<record>.selfpairs.json`): direct raw / refined.", ""]
        lines += [f"- {n}: {r['n_pairs_400']} pairs, direct raw {_fmt(r['direct_raw_400'])}, refined "
                  f"{_fmt(r.get('direct_zoomout_400'))}" + (" (the shipped default)" if r.get("shipped") else "")
                  for n, r in conv]
    readout = [(n, r) for n, r in rows.items() if r.get("direct_readout") is not None]
    if readout:
        lines += ["", "The feature read-out of the same evaluation (no refinement: each raw functional map read out "
                  "once at the network's k (30; 50 for the 50 x 50 layer) with its per-vertex features beside its spectral "
                  "embedding, "
                  "`evaluate.py --readout_feature_weight`), against the raw target (direct "
                  f"{BEYOND_TARGETS['direct_raw']}):", ""]
        lines += [f"- {n}: direct {_fmt(r['direct_readout'])} ("
                  + ("met" if r["direct_readout"] <= BEYOND_TARGETS["direct_raw"] else
                     f"misses by {r['direct_readout'] - BEYOND_TARGETS['direct_raw']:.2f}")
                  + f"), symmetric {_fmt(r['symmetric_readout'])}, self-symmetry "
                  f"{_fmt(r['self_symmetry_readout'])}" for n, r in readout]
    missing = [(name, c) for name, row in rows.items() if row["source"] == "measured"
               for c in COLUMNS if row.get(c) is None and old_rows.get(name, {}).get(c) is not None]
    if missing:
        lines += ["", f"Cells marked \"{NO_RECORD}\": the run's summary (`{out_name}.json`, `rows`) holds a mean "
                  "for each, computed from a result cache that was not committed; without the per-pair records "
                  "those means cannot be re-derived here, so this table does not repeat them."]
    lines += [
        "",
        "Curves (cumulative geodesic error, [n] = pairs): " + ", ".join(
            f"`{out_name}_{k}.png`" for k in summary.get("figures", {})) + " (from the run, not re-rendered).",
        "",
        "Paper rows: the number of a method refined by something other than ZoomOut (BCICP, MapTree) sits in "
        "the column of its final map. Self-symmetry: every shape of the pairs (learned) or the source shapes of "
        "the pairs (baselines).",
        "",
        f"Landmarks: the learned model is scored on all template landmarks; the baselines on "
        f"{summary.get('baseline_landmarks', 'all')} of them (a fixed random subset, the same on every pair; an "
        "unbiased estimate of the all-landmark mean that bounds the exact-geodesic cost of their far-off matches).",
    ]
    for key, label in (("on_baseline_subset", "baselines"), ("on_pyfm_subset", "pyfm")):
        sub = table.get(key)
        if not sub:
            continue
        old_sub = summary.get(key) or {}
        lines += ["", f"On the {label} subset ({summary['pairs'][label]} pairs, listed in the JSON), every measured "
                  "row on the same pairs:", "",
                  markdown_table(["method", *metrics],
                                 [[name] + [_cell(row.get(c), (old_sub.get(name) or {}).get(c)) for c in COLUMNS]
                                  for name, row in sub.items()], "l" * (1 + len(metrics)))]
    t = summary.get("timing", {})
    if t:
        lines += ["", "Time per item (mean and median; the first item of a run includes compilation; "
                  "on the machine of the run that computed it; from the run's summary):", ""]
        names = {"wks": WKS_ZO + " (direct map, per pair)", "axiomatic": AXIOMATIC + " (direct + symmetric, per pair)",
                 "axiomatic_self": AXIOMATIC + " (self-symmetry, per shape)", "pyfm": PYFM + " (direct + symmetric, per pair)",
                 "pyfm_self": PYFM + " (self-symmetry, per shape)"}
        for k, label in names.items():
            if k in t:
                lines.append(f"- {label}: {t[k]['mean_total_s']:.1f} s / {t[k]['median_total_s']:.1f} s "
                             f"({t[k]['n_items']} items)")
        if "learned_eval_s" in t:
            n = (rows.get(LEARNED) or {}).get("n_pairs") or old_rows.get(LEARNED, {}).get("n_pairs")
            lines.append(f"- {LEARNED}: evaluation {t['learned_eval_s'] / 60:.1f} min for {n} pairs "
                         "(raw + ZoomOut, direct + symmetric, and self-symmetry)")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Re-rendering every committed table
# ---------------------------------------------------------------------------------------------

#: Evaluation records of the committed FAUST_r checkpoint, in order of preference: the full
#: evaluation (raw and ZoomOut) first, the raw-only one after it.
LEARNED_RECORD_FILES = ("faust_xyz_test380.json", "faust_cpu_test380_raw.json")
