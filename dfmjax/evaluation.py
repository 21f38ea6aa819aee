"""Scoring a matcher on a dataset: direct, symmetric and self-symmetry errors, raw and refined.

Protocol (docs/method.md §4): for each ordered pair (a, b) the point map a -> b is scored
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
    """One 0-based integer per line (docs/method.md), written atomically."""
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
    devices: Optional[Sequence] = None,
    shard_processes: bool = False,
) -> Dict:
    """Evaluate ``matcher`` (a :class:`dfmjax.inference.Matcher`) on ``pairs`` of ``dataset``.

    Returns a JSON-able dict with keys ``raw`` and (if ``refine``) ``zoomout``,
    each holding mean ``direct``, ``symmetric``, ``self_symmetry`` errors (x100)
    and ``per_pair`` / ``per_shape`` values, plus ``n_pairs``, ``geodesics``,
    ``wall_time_s`` and ``_landmark_errors`` (per-landmark normalised errors, for
    curves; drop before writing JSON).

    Scaling out (:mod:`dfmjax.distributed`); the result is the same either way, in the
    same order, bit for bit (only ``wall_time_s`` differs):

    Args:
      devices: match the pairs on these local devices concurrently (one thread per device,
        :func:`~dfmjax.distributed.map_over_devices`); default: the default device.
      shard_processes: in a multi-process run (``jax.distributed``), process ``p`` scores the
        pairs whose target shape it owns (:func:`~dfmjax.distributed.owner_of_targets`, so it
        computes only its targets' geodesics) and every process gets the gathered result;
        only process 0 writes ``save_maps``. Every process must call ``evaluate`` alike.
    """
    import jax
    from tqdm import tqdm

    from dfmjax import distributed as dist

    t0 = time.time()
    pairs = [tuple(p) for p in pairs]
    names = sorted({n for p in pairs for n in p})
    n_parts, part = (jax.process_count(), jax.process_index()) if shard_processes else (1, 0)
    owner = dist.owner_of_targets(names, n_parts)
    my_pairs = [i for i, (_, b) in enumerate(pairs) if owner[b] == part]
    my_shapes = [n for n in names if owner[n] == part and dataset.has_symmetry(n)]
    my_names = sorted({n for i in my_pairs for n in pairs[i]} | set(my_shapes))
    prepared, desc = {}, {}
    for n in tqdm(my_names, desc="descriptors", disable=not progress, file=sys.stderr):
        prepared[n] = matcher.prepare(dataset.mesh(n))
        desc[n] = matcher.descriptors(prepared[n])
    geo = {}

    def geo_of(n):
        if n not in geo:
            geo[n] = GeodesicDistances(dataset.mesh(n), mode=geodesics, workers=workers)
        return geo[n]

    stages = ["raw"] + (["zoomout"] if refine else [])
    pair_kinds = (("direct", "direct_ab"), ("symmetric", "symmetric_ab"))
    self_kinds = (("self_symmetry", "self_a"),)
    jobs = [(pairs[i][0], pairs[i][1], pair_kinds) for i in my_pairs] + [(n, n, self_kinds) for n in my_shapes]

    def match(job):
        a, b, kinds = job
        return matcher.match_prepared(prepared[a], prepared[b], which=tuple(w for _, w in kinds), refine=refine,
                                      desc_a=desc[a], desc_b=desc[b])

    results = (match(j) for j in jobs) if devices is None else dist.map_over_devices(match, jobs, devices)
    # records[j][stage][kind] = (per-landmark errors, point map or None)
    records = []
    bar = tqdm(zip(jobs, results), total=len(jobs), desc="pairs", disable=not progress, file=sys.stderr)
    for (a, b, kinds), r in bar:
        rec = {}
        for stage, maps in (("raw", r.raw), ("zoomout", r.refined)):
            if stage in stages:
                rec[stage] = {kind: (landmark_errors(maps[w], dataset.ground_truth(a, b, kind), geo_of(b)),
                                     maps[w] if save_maps else None) for kind, w in kinds}
        records.append(rec)
    parts = dist.gather_objects((my_pairs, my_shapes, records)) if n_parts > 1 else [(my_pairs, my_shapes, records)]
    pair_rec, shape_rec = {}, {}
    for mp, ms, recs in parts:
        pair_rec.update(zip(mp, recs[: len(mp)]))
        shape_rec.update(zip(ms, recs[len(mp):]))

    # assembly, in the order of ``pairs`` and of the sorted shape names
    out = {s: {"per_pair": [], "per_shape": []} for s in stages}
    lm_err = {s: {"direct": [], "symmetric": [], "self_symmetry": []} for s in stages}
    write = bool(save_maps) and (not shard_processes or jax.process_index() == 0)
    if write:
        os.makedirs(os.path.join(save_maps, "raw"), exist_ok=True)

    def emit(stage, rec, row, stem):
        for kind, (e, p2p) in rec[stage].items():
            lm_err[stage][kind].append(e)
            row[kind] = float(100 * e.mean())
            if write:
                d = os.path.join(save_maps, "raw") if stage == "raw" else save_maps
                save_point_map(os.path.join(d, f"{stem}.{kind}.txt"), p2p)

    for i, (a, b) in enumerate(pairs):
        for stage in stages:
            row = {"source": a, "target": b}
            emit(stage, pair_rec[i], row, f"{a}__{b}")
            out[stage]["per_pair"].append(row)
    for n in names:
        if n in shape_rec:
            for stage in stages:
                row = {"shape": n}
                emit(stage, shape_rec[n], row, n)
                out[stage]["per_shape"].append(row)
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
