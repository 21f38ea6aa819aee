"""One match of two meshes in stages, with stage lines and a pair cache (what ``dfmjax-match`` runs).

:func:`staged_match` is :meth:`dfmjax.inference.Matcher.match_prepared` cut into the stages a
user waits for, each announced by a :class:`dfmjax.progress.Progress` line: the eigenbasis and
operators of each shape (cached on disk by content), the network (descriptors and per-vertex
features), the functional maps and their refinement (with the candidates and the confidence).
:func:`run_match` adds the proxies of large meshes (:mod:`dfmjax.proxy`) and the pair cache: the
whole :class:`~dfmjax.inference.MatchResult` of a pair, stored under ``<cache>/pair`` and keyed by
both meshes' content, the network's weights, every matcher setting and the code that computes it,
so that a rerun of the same pair reads it back instead of matching again.
"""

from __future__ import annotations

import json
from typing import Optional, Sequence

import numpy as np

from dfmjax import preflight, proxy as proxies, proxy_cost
from dfmjax.cache import atomic_save_npz, cache_dir, content_key, enable_compilation_cache, load_npz
from dfmjax.codekey import code_key
from dfmjax.fmaps import SixMaps
from dfmjax.match_result import POINT_MAPS, MatchResult
from dfmjax.partial import warn_if_partial
from dfmjax.progress import Progress, format_seconds

__all__ = ["staged_match", "match_large", "run_match", "pair_key", "save_result", "load_result"]


def staged_match(matcher, mesh_a, mesh_b, which: Optional[Sequence[str]] = None, refine: bool = True,
                 progress: Optional[Progress] = None):
    """``matcher.match_prepared(matcher.prepare(a), matcher.prepare(b), which, refine)`` with a
    stage line for each part (``progress``; default silent). ``mesh_b`` may be ``mesh_a``."""
    import jax

    progress = progress or Progress(False)
    which = POINT_MAPS if which is None else tuple(which)
    shapes = []
    for mesh in (mesh_a, mesh_b):
        if shapes and mesh is mesh_a:
            shapes.append(shapes[0])
            continue
        with progress.stage(f"eigenbasis and operators of {mesh.name} ({mesh.n_vertices:,} vertices)"):
            shapes.append(matcher.prepare(mesh))
    sa, sb = shapes
    refines = refine and matcher.refines
    with progress.stage("network (descriptors and features)"):
        desc = [matcher.descriptors(s) for s in (sa, sb)]
        feats = [None, None]
        if (refines and matcher.refinement.guided) or matcher.readout_feature_weight:
            feats = [matcher.vertex_features(s) for s in (sa, sb)]
        jax.block_until_ready((desc, [f for f in feats if f is not None]))
    what = "functional maps" + (" and refinement" if refines else "")
    if refines and matcher.candidates is not None:
        what += " of every candidate, and the choice between them"
    with progress.stage(what):
        return matcher.match_prepared(sa, sb, which, refine, desc_a=desc[0], desc_b=desc[1], feats_a=feats[0],
                                      feats_b=feats[1])


def match_large(matcher, mesh_a, mesh_b, which: Sequence[str] = None, refine: bool = True, adapt=None,
                align_to=None, cfg=None, progress=None, warn_partial: bool = True):
    """:meth:`Matcher.match` through proxies: proxies of both meshes (:func:`dfmjax.proxy.proxy_of`,
    cached), the matcher's own path on them (alignment and test-time adaptation too, on the
    proxies), the maps lifted to every vertex (:func:`dfmjax.proxy.lift_result`). ``cfg``: a
    :class:`dfmjax.proxy.ProxyConfig` (default its defaults); ``progress``: a
    :class:`dfmjax.progress.Progress` for stage lines (default: silent); ``warn_partial``: warn of
    a partial shape as :meth:`Matcher.match` does."""
    cfg = cfg or proxies.ProxyConfig()
    progress = progress or Progress(False)
    which = POINT_MAPS if which is None else tuple(which)
    if warn_partial:  # Matcher.match's warning, on the full meshes
        warn_if_partial(mesh_a, mesh_b)
    shapes = []
    for mesh in (mesh_a, mesh_b):
        if shapes and mesh is mesh_a:
            shapes.append(shapes[0])
            continue
        if mesh.n_vertices <= cfg.n_vertices:
            shapes.append(proxies.proxy_of(mesh, cfg, matcher.use_cache))
            continue
        with progress.stage(f"proxy of {mesh.name} ({mesh.n_vertices:,} vertices -> about {cfg.n_vertices:,})"):
            shapes.append(proxies.proxy_of(mesh, cfg, matcher.use_cache))
    pa, pb = shapes
    ma, mb = pa.mesh, pb.mesh
    if align_to is not None:
        (ma, mb), _ = matcher.aligned([ma, mb], align_to)
    m = matcher.adapted([ma, mb], adapt) if adapt else matcher
    result = staged_match(m, ma, mb, which, refine, progress)
    with progress.stage(f"lifting the maps to {mesh_a.n_vertices:,} and {mesh_b.n_vertices:,} vertices"):
        return proxies.lift_result(result, mesh_a, mesh_b, pa, pb, cfg.lift)


# ---- the pair cache ----------------------------------------------------------------------------
def _params_key(params) -> str:
    import jax

    return content_key(*[np.asarray(x) for x in jax.tree_util.tree_leaves(params)])


def pair_key(matcher, mesh_a, mesh_b, which, refine: bool, proxy_cfg) -> str:
    """The pair cache's key: both meshes (vertices, faces, name), the weights, every setting of
    the matcher, the proxy settings and the code of the modules that compute a match."""
    settings = {name: repr(getattr(matcher, name, None)) for name in
                ("model", "refinement", "candidates", "k_refine", "zoomout_step", "quantum",
                 "readout_feature_weight")}
    return content_key(mesh_a.vertices, mesh_a.faces, mesh_b.vertices, mesh_b.faces,
                       names=[mesh_a.name, mesh_b.name], params=_params_key(matcher.params), settings=settings,
                       which=list(which), refine=bool(refine), proxy=repr(proxy_cfg),
                       code=code_key(modules=["inference", "proxy", "match_run"]), v=1)


def save_result(path: str, result) -> None:
    """A :class:`~dfmjax.inference.MatchResult` as one ``.npz`` (atomically)."""
    arrays = {f"fmaps/{f}": np.asarray(v) for f, v in zip(result.fmaps._fields, result.fmaps)}
    for part in ("raw", "refined", "readout"):
        for name, v in getattr(result, part).items():
            arrays[f"{part}/{name}"] = np.asarray(v, np.int32)
    for cand, maps in result.candidates.items():
        for name, v in maps.items():
            arrays[f"candidates/{cand}/{name}"] = np.asarray(v, np.int32)
    meta = {"confidence": result.confidence, "chosen": result.chosen, "energies": result.energies}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    atomic_save_npz(path, **arrays)


def load_result(path: str):
    """The :class:`~dfmjax.inference.MatchResult` saved by :func:`save_result`, or ``None`` when
    the file is missing or unreadable."""
    z = load_npz(path, expect=("meta",))
    if z is None:
        return None
    try:
        meta = json.loads(bytes(z["meta"]).decode())
        fmaps = SixMaps(*(z[f"fmaps/{f}"] for f in SixMaps._fields))
        parts = {p: {k.split("/", 1)[1]: z[k].astype(np.int64) for k in z if k.startswith(p + "/")}
                 for p in ("raw", "refined", "readout")}
        cands = {}
        for k in z:
            if k.startswith("candidates/"):
                _, cand, name = k.split("/")
                cands.setdefault(cand, {})[name] = z[k].astype(np.int64)
        return MatchResult(fmaps, parts["raw"], parts["refined"], parts["readout"], meta["confidence"],
                           meta["chosen"], cands, meta["energies"])
    except (KeyError, ValueError, TypeError):
        return None


def run_match(matcher, mesh_a, mesh_b, which: Optional[Sequence[str]] = None, refine: bool = True, proxy=None,
              progress: Optional[Progress] = None, pair_cache: bool = True):
    """Match two meshes as :meth:`Matcher.match` does (proxies above the threshold:
    :func:`dfmjax.proxy.resolve` of ``proxy``), with stage lines and the pair cache (read and
    written when ``pair_cache`` and the matcher's ``use_cache``)."""
    import os

    progress = progress or Progress(False)
    which = POINT_MAPS if which is None else tuple(which)
    cfg = proxies.resolve(proxy, mesh_a, mesh_b)
    path = None
    if pair_cache and matcher.use_cache:
        path = os.path.join(cache_dir(), "pair", pair_key(matcher, mesh_a, mesh_b, which, refine, cfg) + ".npz")
        if os.path.exists(path):
            with progress.stage("maps of this pair from the cache") as info:
                got = load_result(path)
                info["note"] = f"cached: pair ({path})" if got is not None else "unreadable: matching again"
            if got is not None:
                return got
    warn_if_partial(mesh_a, mesh_b)
    if cfg is not None:
        result = match_large(matcher, mesh_a, mesh_b, which, refine, cfg=cfg, progress=progress, warn_partial=False)
    else:
        result = staged_match(matcher, mesh_a, mesh_b, which, refine, progress)
    if path is not None:
        save_result(path, result)
    return result


# ---- the command's flags and its plan line ------------------------------------------------------
def define_flags() -> None:
    """``dfmjax-match``'s flags for large meshes and progress (once)."""
    from absl import flags

    if "proxy" in flags.FLAGS:
        return
    flags.DEFINE_enum("proxy", "auto", ["auto", "on", "off"], "Match large meshes through proxies of about "
                      "--proxy_vertices vertices and lift the maps to every vertex (dfmjax.proxy): auto: when a "
                      "mesh has more than --proxy_above vertices; on: always; off: never.")
    flags.DEFINE_integer("proxy_above", proxies.PROXY_ABOVE, "With --proxy auto: the vertex count above which a "
                         "mesh is matched through a proxy.")
    flags.DEFINE_integer("proxy_vertices", proxies.PROXY_VERTICES, "Vertices of each proxy.")
    flags.DEFINE_bool("quiet", False, "No stage lines and no estimate on stderr.")


def check_flags(FLAGS) -> None:
    """The large-mesh flags, with the other flags: before anything is read."""
    preflight.check_int("--proxy_above", FLAGS.proxy_above, 0)
    preflight.check_int("--proxy_vertices", FLAGS.proxy_vertices, 1000, why="the network and its refinement "
                        "were tuned on 5,000-vertex shapes")


def plan(FLAGS, mesh_a, mesh_b, kw, load_s: Optional[float] = None) -> "tuple":
    """For the command, once every input has been checked and before any work: the proxy option
    of :func:`run_match` and its :class:`~dfmjax.progress.Progress`. A run that cannot fit in
    memory is refused first (:func:`dfmjax.proxy_cost.check_fits`: one error line); then, unless
    ``--quiet``, the loading stage's line (``load_s``: its time) and the estimate line. Turns on
    the persistent compilation cache (:func:`dfmjax.cache.enable_compilation_cache`)."""
    option = {"off": False, "on": proxies.ProxyConfig(above=0, n_vertices=FLAGS.proxy_vertices),
              "auto": proxies.ProxyConfig(above=FLAGS.proxy_above, n_vertices=FLAGS.proxy_vertices)}[FLAGS.proxy]
    cfg = proxies.resolve(option, mesh_a, mesh_b)
    est = proxy_cost.estimate(mesh_a.n_vertices, mesh_b.n_vertices, cfg, refines=kw.get("refinement") is not None)
    available = proxy_cost.available_memory()
    proxy_cost.check_fits(est, mesh_a.n_vertices, mesh_b.n_vertices, available)
    progress = Progress(not FLAGS.quiet)
    if load_s is not None:
        progress.line(f"loading {FLAGS.source} and {FLAGS.target}: {format_seconds(load_s)}")
    progress.line(proxy_cost.estimate_line(est, mesh_a.n_vertices, mesh_b.n_vertices, available))
    enable_compilation_cache()
    return (False if cfg is None else cfg), progress
