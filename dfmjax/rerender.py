"""Every committed table re-rendered from the committed per-pair records, and the README's
quoted tables refreshed from them (``benchmarks/reproduce.py --from_committed``).

Each table is a pure function of its records (docs/method.md §5): the FAUST_r reproduce table
(:mod:`dfmjax.reporting`), the robustness table (:mod:`dfmjax.robustness`) and the demo's
(:mod:`dfmjax.reporting_demo`). Nothing here runs a model or computes a geodesic. Which further
learned rows the reproduce table shows is the caller's ledger (``extra_learned``: ``(row name,
record file)`` pairs; the benchmarks keep theirs in ``benchmarks/reproduce_rows.py``).
"""

from __future__ import annotations

import json
import os
from typing import Dict, Mapping, Optional, Sequence, Tuple

from dfmjax.reporting import LEARNED_RECORD_FILES, learned_400, reproduce_markdown, reproduce_table
from dfmjax.reporting_demo import demo_markdown
from dfmjax.robustness import robustness_aggregate, robustness_markdown

__all__ = ["render_committed", "extra_learned_rows", "refresh_readme"]


def _load(path: str):
    with open(path) as f:
        return json.load(f)


def _extra_learned(results_dir: str, extra_learned: Sequence[Tuple[str, str]]):
    """``[(row name, record file, its records)]`` of the ledger ``extra_learned`` (``(row name,
    record file)`` pairs) whose record file is in ``results_dir``."""
    out = []
    for name, f in extra_learned:
        if not os.path.isfile(os.path.join(results_dir, f)):
            continue
        out.append((name, f, _with_companion(results_dir, f)))
    return out


def _with_companion(results_dir: str, record_file: str) -> Dict:
    """An evaluation record, with its companion (the same model's 20 self-pairs: the 400-pair
    convention's columns) as ``self_pairs`` where that file is there."""
    res = _load(os.path.join(results_dir, record_file))
    companion = os.path.join(results_dir, self_pairs_file(record_file))
    return dict(res, self_pairs=_load(companion)) if os.path.isfile(companion) else res


def self_pairs_file(record_file: str) -> str:
    """The companion record of an evaluation record: the same settings on FAUST_r's 20 test
    self-pairs (``tr_reg_080 -> tr_reg_080``, ...), ``<stem>.selfpairs.json``."""
    return os.path.splitext(record_file)[0] + ".selfpairs.json"


def learned_row_400(results_dir: str, files: Optional[Sequence[str]] = None) -> Dict[str, float]:
    """The committed checkpoint's row's 400-pair columns (:func:`dfmjax.reporting.learned_400`)
    from its records ``files`` in ``results_dir`` (default :data:`LEARNED_RECORD_FILES`) and their
    companions; empty if none has one."""
    files = [f for f in (files or LEARNED_RECORD_FILES) if os.path.isfile(os.path.join(results_dir, f))]
    return learned_400([(f, _with_companion(results_dir, f)) for f in files])


def extra_learned_rows(results_dir: str, extra_learned: Sequence[Tuple[str, str]]) -> Dict[str, Dict]:
    """The further learned rows of the reproduce table (the ledger ``extra_learned``, ``(row name,
    record file)`` pairs, those whose record file is in ``results_dir``) as
    ``reproduce_faust.json`` keeps them: ``{name: {column: mean, ..., "source": "measured",
    "n_pairs", "records": file}}``, the feature read-out's columns included where the records
    have them."""
    extra = _extra_learned(results_dir, extra_learned)
    rows = reproduce_table([], None, [], [], extra_learned=extra)["rows"]
    return {name: dict(rows[name], records=f) for name, f, _ in extra}


def render_committed(results_dir: str, extra_learned: Sequence[Tuple[str, str]] = ()) -> Dict[str, str]:
    """Every committed table, re-rendered from the committed records in ``results_dir``
    (``benchmarks/results``): ``{file name: Markdown}`` for ``reproduce_faust.md``,
    ``robustness.md`` and ``demo.md``, each only where its inputs are there. ``extra_learned``:
    the further learned rows of the reproduce table, ``(row name, record file)`` each, shown
    where the record file is in ``results_dir`` (``benchmarks/reproduce_rows.py``).

    Inputs: ``reproduce_faust.json`` (the run's summary and, when the run kept them, its
    ``records``) with the learned model's evaluation records (``records.learned_files``,
    default :data:`LEARNED_RECORD_FILES`, the ones present); ``robustness.json``
    (``per_pair`` and ``meta``); ``demo.json`` (``records``).
    """
    out = {}
    path = os.path.join(results_dir, "reproduce_faust.json")
    if os.path.isfile(path):
        summary = _load(path)
        rec = summary.get("records") or {}
        files = rec.get("learned_files") or [f for f in LEARNED_RECORD_FILES
                                            if os.path.isfile(os.path.join(results_dir, f))]
        learned = [(f, _with_companion(results_dir, f)) for f in files]
        pairs = summary.get("pairs", {})
        b_pairs = pairs.get("baseline_subset")
        if not isinstance(b_pairs, list):  # "all evaluated pairs": the learned model's
            b_pairs = pairs.get("learned_subset") if isinstance(pairs.get("learned_subset"), list) else \
                [(r["source"], r["target"]) for r in learned[0][1]["raw"]["per_pair"]] if learned else []
        p_pairs = pairs.get("pyfm_subset", [])
        subsets = {k: (b_pairs if k == "on_baseline_subset" else p_pairs)
                   for k in ("on_baseline_subset", "on_pyfm_subset") if summary.get(k)}
        extra = _extra_learned(results_dir, extra_learned)
        table = reproduce_table(learned, rec.get("baselines"), b_pairs, p_pairs, subsets, extra_learned=extra)
        names = {f: f"`{f}`" + (" (raw maps only)" if "zoomout" not in dict(learned)[f] else "") for f in files}
        names.update({f: f"`{f}`" for _, f, _ in extra})
        names["records"] = "`reproduce_faust.json` (`records`)"
        out["reproduce_faust.md"] = reproduce_markdown(summary, table, "reproduce_faust", names)
    path = os.path.join(results_dir, "robustness.json")
    if os.path.isfile(path):
        rob = _load(path)
        meta = rob["meta"]
        res = robustness_aggregate(rob["per_pair"], meta["stages"], meta["kinds"], meta["levels"])
        out["robustness.md"] = robustness_markdown(res, meta)
    path = os.path.join(results_dir, "demo.json")
    if os.path.isfile(path):
        out["demo.md"] = demo_markdown(_load(path))
    return out


_MARK = "<!-- rendered from benchmarks/results/"


def refresh_readme(readme: str, texts: Mapping[str, str]) -> str:
    """Refresh the README tables marked ``<!-- rendered from benchmarks/results/X -->``: each
    row becomes the row of X's table (same header) with the same first cell, so quoted
    tables follow their re-rendered sources (``tests/test_reporting.py`` checks they do)."""
    lines = readme.split("\n")
    out, i = [], 0
    while i < len(lines):
        out.append(lines[i])
        if lines[i].startswith(_MARK) and lines[i].endswith("-->"):
            src = texts.get(lines[i][len(_MARK):-3].strip())
            j = i + 1
            block = []
            while j < len(lines) and lines[j].startswith("|"):
                block.append(lines[j])
                j += 1
            if src is not None and block:
                src_lines = src.split("\n")
                if block[0] in src_lines:
                    k = src_lines.index(block[0])
                    table = []
                    while k < len(src_lines) and src_lines[k].startswith("|"):
                        table.append(src_lines[k])
                        k += 1
                    by_first = {t.split("|")[1].strip(): t for t in table[2:]}
                    block = block[:2] + [by_first.get(b.split("|")[1].strip(), b) for b in block[2:]]
            out.extend(block)
            i = j
            continue
        i += 1
    return "\n".join(out)
