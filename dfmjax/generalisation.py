"""The generalisation table: models x (FAUST_r test, its stress sets, the rearing horse).

Library logic of ``experiments/generalisation.py`` (which only orchestrates): which pairs
each set scores, how a set's evaluation becomes a row cell, and the markdown table.

Sets (names are the keys of ``benchmarks/results/generalisation.json``):

================== ==========================================================================
``faust_test``     FAUST_r test shapes as they are
``faust_so3``      each target under a random rotation (:mod:`dfmjax.stress_sets`)
``faust_rigid_scale`` each target translated and scaled (log-uniform 0.1-10)
``faust_flipped``  each target with its faces wound the other way
``faust_resampled`` each target re-meshed (levels 1-5 of the perturbation generator)
``horse15``        TOSCA horses -> horse15, which rears on its hind legs (horse models)
================== ==========================================================================

Pairs: with ``subset="cycle"`` every test shape is the source of one pair and the
(stressed) target of one: ``s_i -> t_{i+1}`` in the split's order (20 pairs on FAUST_r),
the same source/target identities in every set, so the columns are paired; ``"all"``
takes every pair of the set's ``pairs.txt`` (380 on FAUST_r). Self-symmetry is scored on
the targets only. Rigidly moved, scaled or winding-flipped copies are scored with the
geodesics of their original shape (identical, up to the scale that the normalisation
removes), so those sets cost no new geodesics.
"""

from __future__ import annotations

import json
import os
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

from dfmjax.datasets import read_pairs
from dfmjax.errors import DfmError
from dfmjax.reporting import markdown_table

__all__ = ["SETS", "RIGID_SETS", "canonical", "cycle_pairs", "set_pairs", "cell", "within", "markdown"]

SETS = ("faust_test", "faust_so3", "faust_rigid_scale", "faust_flipped", "faust_resampled", "horse15")
RIGID_SETS = ("faust_so3", "faust_rigid_scale", "faust_flipped")
FIELDS = ("n_pairs", "direct_raw", "symmetric_raw", "direct_zoomout", "symmetric_zoomout", "self_symmetry_zoomout")


def canonical(name: str) -> str:
    """The original shape of a stressed copy (``tr_reg_081__so3`` -> ``tr_reg_081``)."""
    return name.split("__")[0]


def cycle_pairs(sources: Sequence[str], candidates: Sequence[Tuple[str, str]]) -> List[Tuple[str, str]]:
    """``s_i -> (copy of) s_{i+1}``: for each source the first candidate pair whose target is
    (a copy of) the next source in order; sources without one are skipped."""
    out = []
    for i, s in enumerate(sources):
        nxt = sources[(i + 1) % len(sources)]
        for a, b in candidates:
            if a == s and canonical(b) == nxt and b != s:
                out.append((a, b))
                break
    return out


def set_pairs(name: str, dataset, subset: str = "cycle", pairs_file: Optional[str] = None) -> List[Tuple[str, str]]:
    """The pairs a set scores (module docstring). ``pairs_file``: the stress set's ``pairs.txt``."""
    if subset not in ("cycle", "all"):
        raise DfmError(f"unknown pair subset {subset!r}: expected 'cycle' or 'all'")
    if name == "horse15":
        sources = [n for n in dataset.split("test") if n != "horse15"]
        return [(s, "horse15") for s in sources] if subset == "all" else [(s, "horse15") for s in sources[:2]]
    if name == "faust_test":
        test = dataset.split("test")
        return dataset.pairs("test") if subset == "all" else cycle_pairs(test, dataset.pairs("test"))
    cand = read_pairs(pairs_file) if pairs_file else dataset.pairs("test")
    if subset == "all":
        return list(cand)
    sources = sorted({a for a, _ in cand}, key=lambda n: [a for a, _ in cand].index(n))
    return cycle_pairs(sources, cand)


def cell(res: Mapping) -> Dict[str, Optional[float]]:
    """A set's cell of the table from an :func:`dfmjax.evaluation.evaluate` result."""
    def get(stage, kind):
        return None if stage not in res else res[stage].get(kind)

    return {"n_pairs": int(res["n_pairs"]), "direct_raw": get("raw", "direct"), "symmetric_raw": get("raw", "symmetric"),
            "self_symmetry_raw": get("raw", "self_symmetry"), "direct_zoomout": get("zoomout", "direct"),
            "symmetric_zoomout": get("zoomout", "symmetric"), "self_symmetry_zoomout": get("zoomout", "self_symmetry")}


def within(value: Optional[float], ref: Optional[float], tol: float = 0.10) -> Optional[bool]:
    """``value <= (1 + tol) * ref`` (None when either is missing)."""
    if value is None or ref is None:
        return None
    return bool(value <= (1.0 + tol) * ref)


def _f(v: Optional[float]) -> str:
    return "–" if v is None else f"{v:.2f}"


def markdown(doc: Mapping) -> str:
    """The table of ``generalisation.json`` (rows: models; columns: sets)."""
    rows = doc["rows"]
    sets = [s for s in SETS if any(s in r["sets"] for r in rows.values())]
    header = ["model"] + [f"{s} ({_n(rows, s)})" for s in sets]
    body = []
    for name, r in rows.items():
        cells = []
        for s in sets:
            c = r["sets"].get(s)
            if c is None:
                cells.append("not run")
                continue
            txt = f"{_f(c['direct_raw'])} · {_f(c['direct_zoomout'])} / {_f(c['symmetric_zoomout'])} / {_f(c['self_symmetry_zoomout'])}"
            ref = r["sets"].get("faust_test")
            if s in RIGID_SETS + ("faust_resampled",) and ref is not None:
                ok = [within(c[k], ref[k]) for k in ("direct_raw", "direct_zoomout", "symmetric_zoomout")]
                txt += " ✓" if all(ok) else " ✗"
            cells.append(txt)
        star = " (shipped)" if doc.get("shipped_model") == name else ""
        body.append([f"{name}{star}", *cells])
    return markdown_table(header, body, "l" * len(header))


def _n(rows: Mapping, s: str) -> str:
    ns = sorted({r["sets"][s]["n_pairs"] for r in rows.values() if s in r["sets"]})
    return "/".join(map(str, ns)) + " pairs"


def load_cells(out_dir: str, model: str) -> Dict[str, Dict]:
    """The per-set records ``<out_dir>/<model>/<set>.json`` written by the experiment."""
    d = os.path.join(out_dir, model)
    out = {}
    for s in SETS:
        p = os.path.join(d, f"{s}.json")
        if os.path.isfile(p):
            with open(p) as f:
                out[s] = json.load(f)
    return out
