"""Scoring a matcher on a dataset: direct, symmetric and self-symmetry errors, raw and refined.

Protocol (docs/method.md §4): for each ordered pair (a, b) the point map a -> b is scored
against the direct ground truth (``a.vts`` with ``b.vts``) and the symmetric
one (``a.vts`` with ``b.sym.vts``); each shape's self-symmetry against
``a.vts`` with ``a.sym.vts``. Errors are exact geodesic errors x100 unless
``geodesics="dijkstra"`` is asked for, and the output says which.

Validation during training (:func:`make_validation_fn`) scores held-back shapes the same way
when they have ground truth, and with the label-free loss of :mod:`dfmjax.unsupervised` when
they have none (:func:`make_label_free_validation_fn`).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import jax
import numpy as np

from dfmjax.scoring import load_point_map  # re-exported: the point-map reader lives there
from dfmjax import distributed as dist
from dfmjax.batching import build_bank
from dfmjax.cache import atomic_write_text
from dfmjax.datasets import ShapeDataset, landmark_subset
from dfmjax.errors import DfmError
from dfmjax.geodesic import GeodesicDistances
from dfmjax.metrics import landmark_errors
from dfmjax.refine import RefineConfig
from dfmjax.train_step import make_loss_fn
from dfmjax.unsupervised import orientation_tensor
from dfmjax.viz import plot_cumulative_curves

__all__ = ["evaluate", "write_results", "curve_paths", "make_validation_fn", "make_label_free_validation_fn",
           "validation_pairs", "save_point_map", "load_point_map"]


def save_point_map(path: str, p2p: np.ndarray) -> None:
    """One 0-based integer per line (docs/method.md), written atomically."""
    atomic_write_text(path, "\n".join(map(str, np.asarray(p2p, np.int64).ravel().tolist())) + "\n")


def _refinement_key(matcher) -> Dict:
    """The matcher's refinement in the records' key, when it is not the paper's ZoomOut (the
    default leaves the key as before, so records of earlier runs stay valid)."""
    rc = getattr(matcher, "refinement", None)
    key = {} if rc is None or rc == RefineConfig(k_end=rc.k_end, step=rc.step) else {"refinement": rc.record()}
    if getattr(matcher, "readout_feature_weight", 0.0):
        key["readout_feature_weight"] = matcher.readout_feature_weight
    if getattr(matcher, "candidates", None) is not None:
        key["candidates"] = matcher.candidates.record()
    return key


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
    records_dir: Optional[str] = None,
    written: Optional[List[str]] = None,
    landmark_rows: Optional[np.ndarray] = None,
    geodesic_cutoff: Optional[float] = None,
    geodesic_mesh: Optional[Callable[[str], Any]] = None,
    self_shapes: Optional[Sequence[str]] = None,
) -> Dict:
    """Evaluate ``matcher`` (a :class:`dfmjax.inference.Matcher`) on ``pairs`` of ``dataset``.

    Returns a JSON-able dict with keys ``raw``, ``readout`` (when the matcher has a
    ``readout_feature_weight``: the maps read out with the features, no refinement) and
    (if ``refine``) ``zoomout``, each holding mean ``direct``, ``symmetric``, ``self_symmetry`` errors (x100)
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
      records_dir: keep a record of every scored pair in this folder (:mod:`dfmjax.records`) and
        reuse the records a previous, interrupted call with the same settings left there, so
        that a rerun resumes; the caller removes the folder once its outputs are written.
      written: a list to which the paths of the point-map files written are appended (so that a
        caller whose later output fails can remove them).
      landmark_rows: score only these template rows (e.g. a fixed
        :func:`dfmjax.datasets.landmark_subset`; default all): bounds the geodesic queries
        per target when maps are poor.
      geodesic_cutoff: :class:`~dfmjax.geodesic.GeodesicDistances`' ``cutoff`` (default its
        own; 0 = truncated exact rows per query, the cheap setting with ``landmark_rows``).
      geodesic_mesh: ``name -> Mesh`` whose geodesics score target ``name`` (default the
        dataset's mesh). For a copy that differs from a shape only by a rigid motion, a
        uniform scale or the winding of its faces (the vertex order kept), the original's
        geodesics are the same (scaled, and the error is normalised by sqrt(area)), so its
        cached rows serve every such copy.
      self_shapes: the shapes whose self-symmetry is scored (default every shape named in
        ``pairs`` that has symmetric ground truth).

    Raises :class:`~dfmjax.errors.DfmError` naming the pair when its functional maps are not
    finite (the pairs scored before it keep their records).
    """
    from tqdm import tqdm

    t0 = time.time()
    pairs = [tuple(p) for p in pairs]
    names = sorted({n for p in pairs for n in p})
    n_parts, part = (jax.process_count(), jax.process_index()) if shard_processes else (1, 0)
    owner = dist.owner_of_targets(names, n_parts)
    my_pairs = [i for i, (_, b) in enumerate(pairs) if owner[b] == part]
    self_set = set(names if self_shapes is None else self_shapes)
    my_shapes = [n for n in names if owner[n] == part and n in self_set and dataset.has_symmetry(n)]
    readout = bool(getattr(matcher, "readout_feature_weight", 0.0))
    stages = ["raw"] + (["readout"] if readout else []) + (["zoomout"] if refine else [])
    pair_kinds = (("direct", "direct_ab"), ("symmetric", "symmetric_ab"))
    self_kinds = (("self_symmetry", "self_a"),)
    # one job per ordered (a, b): a self-pair (a, a) of ``pairs`` and a's self-symmetry share one
    # match, and the job scores the kinds of both
    by_key: Dict[Tuple[str, str], tuple] = {}
    for a, b, kinds in [(pairs[i][0], pairs[i][1], pair_kinds) for i in my_pairs] + [(n, n, self_kinds) for n in my_shapes]:
        by_key[(a, b)] = tuple(dict.fromkeys(by_key.get((a, b), ()) + kinds))  # kinds in order, each once
    jobs = [(a, b, kinds) for (a, b), kinds in by_key.items()]
    store, done = None, {}
    if records_dir:
        from dfmjax.records import PairRecords, settings_digest

        store = PairRecords(records_dir, settings_digest(
            matcher.params, model=matcher.model.to_json(), k_refine=matcher.k_refine,
            zoomout_step=matcher.zoomout_step, refine=bool(refine), geodesics=geodesics, root=dataset.root,
            **_refinement_key(matcher),
            maps=bool(save_maps), stages=stages, v=1,
            **({} if landmark_rows is None else {"rows": np.asarray(landmark_rows).tolist()}),
            **({} if geodesic_cutoff is None else {"cutoff": float(geodesic_cutoff)}),
            **({} if geodesic_mesh is None else {"geo_src": [geodesic_mesh(n).name for n in names]})))
        for a, b, kinds in jobs:
            rec = store.load(a, b)
            if rec is not None and all(st in rec and all(k in rec[st] for k, _ in kinds) for st in stages):
                done[(a, b)] = rec
    todo = [j for j in jobs if (j[0], j[1]) not in done]
    my_names = sorted({n for a, b, _ in todo for n in (a, b)})
    prepared, desc, feats = {}, {}, {}
    guided = readout or (refine and bool(getattr(getattr(matcher, "refinement", None), "guided", False)))
    for n in tqdm(my_names, desc="descriptors", disable=not progress, file=sys.stderr):
        prepared[n] = matcher.prepare(dataset.mesh(n))
        desc[n] = matcher.descriptors(prepared[n])
        if guided:  # per-vertex features for feature-guided ZoomOut, once per shape
            feats[n] = matcher.vertex_features(prepared[n])
    geo = {}

    geo_kw = {} if geodesic_cutoff is None else {"cutoff": float(geodesic_cutoff)}

    def geo_of(n):
        src = n if geodesic_mesh is None else geodesic_mesh(n).name
        if src not in geo:
            mesh = dataset.mesh(n) if geodesic_mesh is None else geodesic_mesh(n)
            geo[src] = GeodesicDistances(mesh, mode=geodesics, workers=workers, **geo_kw)
        return geo[src]

    def gt(a, b, kind):
        return dataset.ground_truth(a, b, kind, rows=landmark_rows)

    def match(job):
        a, b, kinds = job
        return matcher.match_prepared(prepared[a], prepared[b], which=tuple(w for _, w in kinds), refine=refine,
                                      desc_a=desc[a], desc_b=desc[b], feats_a=feats.get(a), feats_b=feats.get(b))

    results = (match(j) for j in todo) if devices is None else dist.map_over_devices(match, todo, devices)
    # done[(a, b)][stage][kind] = (per-landmark errors, point map or None)
    bar = tqdm(zip(todo, results), total=len(jobs), initial=len(jobs) - len(todo), desc="pairs",
               disable=not progress, file=sys.stderr)
    if done and progress:
        bar.write(f"resuming: {len(done)} of {len(jobs)} pairs/shapes from the records in {records_dir}",
                  file=sys.stderr)
    for (a, b, kinds), r in bar:
        rec = {}
        for stage, maps in (("raw", r.raw), ("readout", r.readout), ("zoomout", r.refined)):
            if stage in stages:
                rec[stage] = {kind: (landmark_errors(maps[w], gt(a, b, kind), geo_of(b)),
                                     maps[w] if save_maps else None) for kind, w in kinds}
        if store is not None:
            store.save(a, b, rec)
        done[(a, b)] = rec
    mine = ([done[pairs[i]] for i in my_pairs], [done[(n, n)] for n in my_shapes])
    parts = dist.gather_objects((my_pairs, my_shapes, mine)) if n_parts > 1 else [(my_pairs, my_shapes, mine)]
    pair_rec, shape_rec = {}, {}
    for mp, ms, (rp, rs) in parts:
        pair_rec.update(zip(mp, rp))
        shape_rec.update(zip(ms, rs))

    # assembly, in the order of ``pairs`` and of the sorted shape names
    out = {s: {"per_pair": [], "per_shape": []} for s in stages}
    lm_err = {s: {"direct": [], "symmetric": [], "self_symmetry": []} for s in stages}
    write = bool(save_maps) and (not shard_processes or jax.process_index() == 0)
    written = [] if written is None else written
    if write:
        for stage in stages:
            os.makedirs(save_maps if stage == "zoomout" else os.path.join(save_maps, stage), exist_ok=True)

    def emit(stage, rec, row, stem, kinds):
        for kind, (e, p2p) in ((k, rec[stage][k]) for k, _ in kinds):
            lm_err[stage][kind].append(e)
            row[kind] = float(100 * e.mean())
            if write:
                d = save_maps if stage == "zoomout" else os.path.join(save_maps, stage)
                written.append(os.path.join(d, f"{stem}.{kind}.txt"))
                save_point_map(written[-1], p2p)

    for i, (a, b) in enumerate(pairs):
        for stage in stages:
            row = {"source": a, "target": b}
            emit(stage, pair_rec[i], row, f"{a}__{b}", pair_kinds)
            out[stage]["per_pair"].append(row)
    for n in names:
        if n in shape_rec:
            for stage in stages:
                row = {"shape": n}
                emit(stage, shape_rec[n], row, n, self_kinds)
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


def curve_paths(out: str) -> Dict[str, str]:
    """The cumulative-curve PNGs written beside the JSON ``out``: ``<stem>.<kind>.png``."""
    stem = os.path.splitext(out)[0]
    return {kind: f"{stem}.{kind}.png" for kind in ("direct", "symmetric", "self_symmetry")}


def write_results(res: Dict, out: str, title: str, written: Optional[List[str]] = None) -> List[str]:
    """Write the curves of an :func:`evaluate` result, then its JSON (atomically), to ``out``.

    When a write fails, the files of this run (``written``: e.g. the point maps, plus the
    curves written here) are removed again, so a failed run leaves no partial output.
    Returns the PNG paths.
    """
    import json

    written = [] if written is None else written
    lm = res.pop("_landmark_errors")
    pngs = []
    try:
        for kind, png in curve_paths(out).items():
            curves = {f"{stage}": lm[stage][kind] for stage in lm if len(lm[stage][kind])}
            if curves:
                written.append(png)
                pngs.append(plot_cumulative_curves(curves, png, title=f"{title}: {kind}"))
        res["curves"] = pngs
        atomic_write_text(out, json.dumps(res, indent=1))
    except BaseException:
        for p in written:
            if os.path.isfile(p):
                os.unlink(p)
        raise
    return pngs


def validation_pairs(names: Sequence[str], n_pairs: int, partners: Sequence[str] = ()) -> List[Tuple[str, str]]:
    """``n_pairs`` fixed ordered pairs of distinct shapes among ``names`` (the same for every
    training seed, so that runs differing in seed are compared on the same pairs: the generator
    is seeded with 12345, what seed 0 used before).

    With a single name, each pair joins it to one of ``partners`` (the training shapes), in
    alternating order, so that a lone held-back shape is still validated; raises
    :class:`DfmError` when no pair can be formed."""
    names, partners = list(names), [p for p in partners if p not in set(names)]
    rng = np.random.default_rng(12345)
    if len(names) >= 2:
        idx = rng.choice(len(names), size=(n_pairs, 2))
        return [(names[i], names[j if j != i else (j + 1) % len(names)]) for i, j in idx]
    if len(names) == 1 and partners:
        js = rng.choice(len(partners), size=n_pairs)
        return [(names[0], partners[j]) if t % 2 == 0 else (partners[j], names[0]) for t, j in enumerate(js)]
    raise DfmError(f"validation needs two shapes, got {len(names)} held back and {len(partners)} others")


def make_label_free_validation_fn(cfg, dataset: ShapeDataset, names: Sequence[str],
                                  partners: Sequence[str] = ()) -> Callable:
    """``fn(params, step) -> {"label_free_loss": ..}``: the unsupervised loss of
    :mod:`dfmjax.unsupervised` (``cfg.loss_cfg``'s weights when ``cfg`` is unsupervised, else
    every term at weight 1) on ``cfg.n_val_pairs`` fixed pairs of ``names``
    (:func:`validation_pairs`; ``partners``: the shapes a single name is paired with).

    Reads no correspondence file, so it validates shapes that have none: no augmentation and
    one fixed key for the coupling term's point samples, so that the figure of two steps
    differs only by the parameters. The shapes are pre-processed once, here; the loss is
    compiled on the first call.
    """
    pairs = validation_pairs(names, cfg.n_val_pairs, partners)
    shapes = sorted({n for p in pairs for n in p})
    vcfg = dataclasses.replace(cfg, loss="unsupervised", loss_cfg=() if cfg.supervised else cfg.loss_cfg,
                               point_weight=0.0, augment=False)
    bank = build_bank(dataset, shapes, cfg.model, with_gt=False, orient_fn=orientation_tensor, progress=False)
    row = {n: i for i, n in enumerate(bank.names)}
    rec_m = jax.device_put(bank.take(np.array([row[a] for a, _ in pairs])))
    rec_n = jax.device_put(bank.take(np.array([row[b] for _, b in pairs])))
    loss = jax.jit(make_loss_fn(vcfg))
    key = jax.random.PRNGKey(0)

    def fn(params, step):
        return {"label_free_loss": float(loss(params, rec_m, rec_n, None, key))}

    fn.pairs = pairs
    return fn


def make_validation_fn(cfg, dataset: ShapeDataset, k_refine: int = 0, n_landmarks: int = 500) -> Callable:
    """``fn(params, step) -> {"direct": .., "symmetric": .., "self_symmetry": ..}`` (raw, x100)
    on ``cfg.n_val_pairs`` fixed pairs of ``cfg.val_split`` (default: the training split;
    never the test split).

    Scored on ``n_landmarks`` fixed template rows (0: all) with truncated exact geodesic
    rows, so that a validation of an early, poor model (whose errors reach far beyond any
    local geodesic cutoff) costs seconds, not minutes of full geodesic rows.

    When a shape of that split has no ground truth (``corres/<name>.vts``: an unlabelled
    collection), the validation is label-free instead: :func:`make_label_free_validation_fn`
    on the same split (a single held-back shape paired with the training shapes).
    The returned ``fn.pairs`` lists the pairs it scores."""
    from dfmjax.inference import Matcher  # as before: kept out of this module's import

    which = getattr(cfg, "val_split", "") or cfg.split
    if which == "test":
        raise DfmError("validation never reads the test split (val_split='test')")
    names = dataset.split(which)
    partners = dataset.split(cfg.split) if which != cfg.split else ()
    if not all(dataset.has_landmarks(n) for n in names):
        return make_label_free_validation_fn(cfg, dataset, names, partners)
    pairs = validation_pairs(names, cfg.n_val_pairs, partners)

    matcher = Matcher(cfg.model, None, k_refine=k_refine)  # compiled once, parameters swapped in

    rows = None
    if n_landmarks:
        rows = landmark_subset(len(dataset.landmarks(names[0])), n_landmarks, seed=0)

    def fn(params, step):
        matcher.params = params
        res = evaluate(matcher, dataset, pairs, refine=False, progress=False, landmark_rows=rows,
                       geodesic_cutoff=0.0 if n_landmarks else None)
        return {k: res["raw"][k] for k in ("direct", "symmetric", "self_symmetry")}

    fn.pairs = pairs
    return fn
