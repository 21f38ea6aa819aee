"""How good can a point map read off a k x k functional map be? (issue 14, validation split only)

For each of the refine ablation's 12 validation pairs (``benchmarks/results/refine_ablation.json.records``,
shapes tr_reg_070-079, never trained on) and each kind of map (direct, symmetric, self-symmetry),
the ground-truth functional map ``C`` of size k (landmark least squares,
:meth:`dfmjax.datasets.ShapeDataset.gt_fmap`) is turned into a point map the way ZoomOut's last
step turns its map into one: nearest neighbours of ``evecs_a[:, :k]`` among
``evecs_t[:, :k] @ C.T``. That map is scored like the refine ablation (500 fixed template rows,
truncated exact geodesic rows, x100).

ZoomOut 30 -> 100 ends with exactly such a read-out of a 100 x 100 map, so its figures sit above
this bound unless the read-out itself changes (feature-guided ZoomOut adds the network's features
to it). The bound at k = 100 says which of issue 14's targets a k = 100 spectral read-out can
reach at all.

    python benchmarks/spectral_bound.py --k 30,100,150,200

Writes ``benchmarks/results/spectral_bound_val.{json,md}`` (per-pair values in the JSON; the
Markdown re-rendered from them by ``--render_only``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from _common import run_info, write_report  # noqa: E402

RES = os.path.join(REPO, "benchmarks", "results")
KINDS = ("direct", "symmetric", "self_symmetry")
TARGETS = {"direct": 1.5, "symmetric": 2.3, "self_symmetry": 2.0}  # issue 14


def ablation_pairs(records_dir: str):
    """The refine ablation's pairs ``(a, b)``, from its per-pair record files."""
    if not os.path.isdir(records_dir):
        raise SystemExit(f"error: {records_dir}: no refine-ablation records (run experiments/refine_ablation.py)")
    return [tuple(f[: -len(".json")].split("__")) for f in sorted(os.listdir(records_dir)) if f.endswith(".json")]


def measure(data_root: str, pairs, ks, n_rows: int = 500, progress: bool = True):
    """``{k: [{"source", "target", kind: error x100, ...}, ...]}``."""
    from scipy.spatial import cKDTree
    from tqdm import tqdm

    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.metrics import landmark_errors

    ds = ShapeDataset(data_root)
    names = sorted({n for p in pairs for n in p})
    rows = landmark_subset(len(ds.landmarks(names[0])), n_rows, seed=0)
    geo = {n: GeodesicDistances(ds.mesh(n), mode="exact", cutoff=0.0) for n in names}
    out = {}
    for k in ks:
        out[k] = []
        for a, b in tqdm(pairs, desc=f"k={k}", disable=not progress, file=sys.stderr):
            row = {"source": a, "target": b}
            for kind in KINDS:
                t = a if kind == "self_symmetry" else b
                C_ta = ds.gt_fmap(t, a, kind, k)  # (k, k): functions on t -> functions on a
                emb_t = ds.basis(t, k).evecs[:, :k] @ C_ta.T
                p2p_at = cKDTree(emb_t).query(ds.basis(a, k).evecs[:, :k])[1]
                gt = ds.ground_truth(a, t, kind, rows=rows)
                row[kind] = float(100 * landmark_errors(p2p_at, gt, geo[t]).mean())
            out[k].append(row)
    return out


def render(doc: dict) -> list:
    lines = ["# Spectral read-out bound (val split, 12 pairs, 500 landmark rows, x100)", "",
             "The point map read off the ground-truth k x k functional map by nearest neighbours, as "
             "ZoomOut's last step reads off its own map (`benchmarks/spectral_bound.py`). "
             "Issue 14's targets: " + ", ".join(f"{k} {v}" for k, v in TARGETS.items()) + ".", "",
             "| k | direct | symmetric | self-symmetry |", "|---|---|---|---|"]
    for k, recs in doc["per_pair"].items():
        cells = []
        for kind in KINDS:
            m = float(np.mean([r[kind] for r in recs]))
            cells.append(f"{m:.2f}" + (" (above the target)" if m > TARGETS[kind] else ""))
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data_root", default=os.path.join(REPO, "..", "shared", "data", "FAUST_r"))
    ap.add_argument("--k", default="30,100,150,200", help="basis sizes, comma-separated")
    ap.add_argument("--records", default=os.path.join(RES, "refine_ablation.json.records"))
    ap.add_argument("--render_only", action="store_true", help="re-render the Markdown from the committed JSON")
    ap.add_argument("--noprogress", action="store_true")
    a = ap.parse_args()
    path = os.path.join(RES, "spectral_bound_val.json")
    if a.render_only:
        with open(path) as f:
            doc = json.load(f)
    else:
        try:
            ks = [int(x) for x in a.k.split(",") if x]
        except ValueError:
            raise SystemExit(f"error: bad flag value (--k): {a.k!r}: expected integers like 30,100") from None
        if not ks or min(ks) < 1:
            raise SystemExit(f"error: bad flag value (--k): {a.k!r}: expected positive integers")
        if not os.path.isdir(a.data_root):
            raise SystemExit(f"error: --data_root {a.data_root}: no such folder")
        pairs = ablation_pairs(a.records)
        per_pair = measure(a.data_root, pairs, ks, progress=not a.noprogress)
        doc = dict(run_info(), pairs=[list(p) for p in pairs], rows=500, targets=TARGETS,
                   per_pair={str(k): v for k, v in per_pair.items()},
                   mean={str(k): {kind: float(np.mean([r[kind] for r in v])) for kind in KINDS}
                         for k, v in per_pair.items()})
    write_report(RES, "spectral_bound_val", doc, render(doc))


if __name__ == "__main__":
    main()
