"""Methods compared on the same pairs: the learned model's cached evaluation and the
axiomatic baselines (and an external peer) run and scored per item with a resumable cache.

The library part of ``benchmarks/reproduce.py``: the script trains or reuses a run,
calls :func:`evaluate_learned` and :func:`run_baselines`, and renders the table with
:mod:`dfmjax.reporting`. Every cache here is keyed by :func:`dfmjax.reporting.code_key`
(all library sources), so a changed library never serves numbers of older code.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
import time
from typing import Callable, Dict, Optional, Sequence, Tuple

import numpy as np

from dfmjax import baselines as bl
from dfmjax.cache import atomic_save_npz, atomic_write_text, read_json_lines
from dfmjax.evaluation import evaluate
from dfmjax.inference import Matcher
from dfmjax.metrics import landmark_errors
from dfmjax.reporting import code_key, item_name

__all__ = ["atomic_json", "cache_key", "evaluate_learned", "BaselineCache", "run_baselines", "timing_summary"]


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _key(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def cache_key(obj) -> str:
    """A short digest of a JSON-able description, with :func:`dfmjax.reporting.code_key` in it."""
    return _key({"code": code_key(), **obj})


def atomic_json(path: str, obj) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(obj, indent=1, sort_keys=False) + "\n")


def evaluate_learned(workdir: str, step: int, ds, pairs: Sequence[Tuple[str, str]], geodesics: str = "exact",
                     workers: int = 1, progress: bool = True, log: Callable[[str], None] = _log) -> Dict:
    """:func:`dfmjax.evaluation.evaluate` of the run in ``workdir`` on ``pairs`` (raw and ZoomOut),
    cached as a whole under ``<workdir>/reproduce/`` keyed by the step, the pairs, the geodesics,
    the dataset root and :func:`dfmjax.reporting.code_key`. Returns the evaluation result with
    ``_landmark_errors`` (per-landmark errors, for curves)."""
    key = _key({"step": step, "pairs": pairs, "geodesics": geodesics, "root": ds.root, "code": code_key(), "v": 2})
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
    log(f"[learned] evaluating step {step} on {len(pairs)} pairs ({geodesics} geodesics)")
    matcher = Matcher.from_checkpoint(workdir)
    res = evaluate(matcher, ds, pairs, geodesics=geodesics, refine=True, progress=progress, workers=workers,
                   records_dir=base + "_pairs")  # per-pair records: a killed run resumes where it stopped
    lm = res.pop("_landmark_errors")
    atomic_save_npz(base + ".npz", **{f"{s}/{k}": np.asarray(v, np.float32) for s, d in lm.items() for k, v in d.items()})
    atomic_json(base + ".json", res)
    shutil.rmtree(base + "_pairs", ignore_errors=True)
    res["_landmark_errors"] = lm
    return res



class BaselineCache:
    """``results.jsonl`` (one line per finished item) + ``npz/<method>/<item>.npz`` per-landmark errors."""

    def __init__(self, root):
        self.root = root
        os.makedirs(os.path.join(root, "npz"), exist_ok=True)
        self.path = os.path.join(root, "results.jsonl")
        self.done = {}
        for rec in read_json_lines(self.path):  # a line cut by a kill is skipped
            if os.path.isfile(self._npz(rec["method"], rec["item"])):
                self.done[(rec["method"], rec["item"])] = rec

    def _npz(self, method, item):
        return os.path.join(self.root, "npz", method, item + ".npz")

    def has(self, method, item):
        return (method, item) in self.done

    def put(self, method, item, errors, record):
        os.makedirs(os.path.dirname(self._npz(method, item)), exist_ok=True)
        atomic_save_npz(self._npz(method, item), **{k: np.asarray(v, np.float32) for k, v in errors.items()})
        rec = dict(record, method=method, item=item)
        with open(self.path, "a") as f:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.done[(method, item)] = rec

    def errors(self, method, item):
        with np.load(self._npz(method, item)) as z:
            return {k: z[k] for k in z.files}


def _score(ds, geo_of, maps, a, b, rows=None):
    """Per-landmark errors ``{"<kind>_<stage>": (L,)}`` and means x100 of axiomatic_maps/pyfm_maps output,
    on the template rows ``rows`` (``(5000,) bool``; None: all)."""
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


def run_baselines(ds, geo_of, pairs, pyfm_pairs, cfg, cache_root, rows=None, pyfm_maps: Optional[Callable] = None,
                  progress: bool = True, log: Callable[[str], None] = _log):
    """Run (or read from the per-item cache ``cache_root``) the axiomatic baselines on ``pairs``
    and the external peer ``pyfm_maps`` (``benchmarks/pyfm_peer.pyfm_maps``; the library does
    not import pyFM) on ``pyfm_pairs``, each pair's direct and symmetric maps and each source
    shape's self-symmetry, scored on the landmark ``rows``.

    Returns ``(cache, prep_times, keys)``: the :class:`BaselineCache`, per-shape preparation
    times and this run's ``(method, item)`` keys."""
    from tqdm import tqdm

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
    todo = [w for w in work if not cache.has(w[0], item_name(*w[1]))]
    log(f"[baselines] {len(work) - len(todo)} of {len(work)} items cached in {cache_root}; {len(todo)} to do")
    pyfm_meshes = {}
    if todo and any(m.startswith("pyfm") for m, _ in todo) and pyfm_maps is None:
        raise ValueError("pyFM pairs requested but no pyfm_maps function given")
    for method, (a, b) in tqdm(todo, desc="baselines", disable=not progress, file=sys.stderr):
        item = item_name(a, b)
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
    return cache, prep_times, [(m, item_name(*ab)) for m, ab in work]




def timing_summary(cache, prep_times, keys):
    """Mean / median / total compute time per baseline method over this run's items ``keys``."""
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


