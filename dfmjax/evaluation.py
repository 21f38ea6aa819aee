"""Scoring a matcher on a dataset: direct, symmetric and self-symmetry errors, raw and refined.

Protocol (SPEC.md): for each ordered pair (a, b) the point map a -> b is scored
against the direct ground truth (``a.vts`` with ``b.vts``) and the symmetric
one (``a.vts`` with ``b.sym.vts``); each shape's self-symmetry against
``a.vts`` with ``a.sym.vts``. Errors are exact geodesic errors x100 unless
``geodesics="dijkstra"`` is asked for, and the output says which.
"""

from __future__ import annotations

import os
import sys
import time
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from dfmjax.datasets import ShapeDataset
from dfmjax.geodesic import GeodesicDistances
from dfmjax.metrics import landmark_errors

__all__ = ["evaluate", "make_validation_fn", "save_point_map"]


def save_point_map(path: str, p2p: np.ndarray) -> None:
    """One 0-based integer per line (SPEC.md), written atomically."""
    from dfmjax.cache import atomic_write_text

    atomic_write_text(path, "\n".join(str(int(i)) for i in p2p) + "\n")


def evaluate(
    matcher,
    dataset: ShapeDataset,
    pairs: Sequence[Tuple[str, str]],
    geodesics: str = "exact",
    refine: bool = True,
    save_maps: Optional[str] = None,
    progress: bool = True,
    workers: int = 1,
) -> Dict:
    """Evaluate ``matcher`` (a :class:`dfmjax.inference.Matcher`) on ``pairs`` of ``dataset``.

    Returns a JSON-able dict with keys ``raw`` and (if ``refine``) ``zoomout``,
    each holding mean ``direct``, ``symmetric``, ``self_symmetry`` errors (x100)
    and ``per_pair`` / ``per_shape`` values, plus ``n_pairs``, ``geodesics``,
    ``wall_time_s`` and ``_landmark_errors`` (per-landmark normalised errors, for
    curves; drop before writing JSON).
    """
    from tqdm import tqdm

    t0 = time.time()
    names = sorted({n for p in pairs for n in p})
    prepared, desc = {}, {}
    for n in tqdm(names, desc="descriptors", disable=not progress, file=sys.stderr):
        prepared[n] = matcher.prepare(dataset.mesh(n))
        desc[n] = matcher.descriptors(prepared[n])
    geo = {}

    def geo_of(n):
        if n not in geo:
            geo[n] = GeodesicDistances(dataset.mesh(n), mode=geodesics, workers=workers)
        return geo[n]

    stages = ["raw"] + (["zoomout"] if refine else [])
    out = {s: {"per_pair": [], "per_shape": []} for s in stages}
    lm_err = {s: {"direct": [], "symmetric": [], "self_symmetry": []} for s in stages}
    if save_maps:
        os.makedirs(os.path.join(save_maps, "raw"), exist_ok=True)

    def record_map(stage, kind, p2p, a, b, row):
        e = landmark_errors(p2p, dataset.ground_truth(a, b, kind), geo_of(b))
        lm_err[stage][kind].append(e)
        row[kind] = float(100 * e.mean())

    bar = tqdm(pairs, desc="pairs", disable=not progress, file=sys.stderr)
    for a, b in bar:
        r = matcher.match_prepared(prepared[a], prepared[b], which=("direct_ab", "symmetric_ab"), refine=refine,
                                   desc_a=desc[a], desc_b=desc[b])
        for stage, maps in (("raw", r.raw), ("zoomout", r.refined)):
            if stage not in out:
                continue
            row = {"source": a, "target": b}
            record_map(stage, "direct", maps["direct_ab"], a, b, row)
            record_map(stage, "symmetric", maps["symmetric_ab"], a, b, row)
            out[stage]["per_pair"].append(row)
            if save_maps:
                d = os.path.join(save_maps, "raw") if stage == "raw" else save_maps
                save_point_map(os.path.join(d, f"{a}__{b}.direct.txt"), maps["direct_ab"])
                save_point_map(os.path.join(d, f"{a}__{b}.symmetric.txt"), maps["symmetric_ab"])
        if progress:
            bar.set_postfix(direct=f"{np.mean([p['direct'] for p in out[stages[-1]]['per_pair']]):.2f}")
    for n in tqdm(names, desc="self-symmetry", disable=not progress, file=sys.stderr):
        if not dataset.has_symmetry(n):
            continue
        r = matcher.match_prepared(prepared[n], prepared[n], which=("self_a",), refine=refine, desc_a=desc[n], desc_b=desc[n])
        for stage, maps in (("raw", r.raw), ("zoomout", r.refined)):
            if stage not in out:
                continue
            row = {"shape": n}
            record_map(stage, "self_symmetry", maps["self_a"], n, n, row)
            out[stage]["per_shape"].append(row)
            if save_maps:
                d = os.path.join(save_maps, "raw") if stage == "raw" else save_maps
                save_point_map(os.path.join(d, f"{n}.self_symmetry.txt"), maps["self_a"])
    for stage in stages:
        pp, ps = out[stage]["per_pair"], out[stage]["per_shape"]
        out[stage]["direct"] = float(np.mean([p["direct"] for p in pp])) if pp else None
        out[stage]["symmetric"] = float(np.mean([p["symmetric"] for p in pp])) if pp else None
        out[stage]["self_symmetry"] = float(np.mean([p["self_symmetry"] for p in ps])) if ps else None
    out["n_pairs"] = len(pairs)
    out["n_shapes"] = len(names)
    out["geodesics"] = geodesics if geodesics == "exact" else f"{geodesics} (APPROXIMATE)"
    out["wall_time_s"] = time.time() - t0
    out["_landmark_errors"] = {
        s: {k: (np.concatenate(v) if v else np.zeros(0)) for k, v in d.items()} for s, d in lm_err.items()
    }
    return out


def make_validation_fn(cfg, dataset: ShapeDataset, k_refine: int = 0) -> Callable:
    """``fn(params, step) -> {"direct": .., "symmetric": .., "self_symmetry": ..}`` (raw, x100)
    on ``cfg.n_val_pairs`` fixed pairs of the TRAINING split (never the test split)."""
    from dfmjax.inference import Matcher

    names = dataset.split(cfg.split)
    rng = np.random.default_rng(cfg.seed + 12345)
    idx = rng.choice(len(names), size=(cfg.n_val_pairs, 2))
    pairs = [(names[i], names[j if j != i else (j + 1) % len(names)]) for i, j in idx]

    matcher = Matcher(cfg.model, None, k_refine=k_refine)  # compiled once, parameters swapped in

    def fn(params, step):
        matcher.params = params
        res = evaluate(matcher, dataset, pairs, refine=False, progress=False)
        return {k: res["raw"][k] for k in ("direct", "symmetric", "self_symmetry")}

    return fn
