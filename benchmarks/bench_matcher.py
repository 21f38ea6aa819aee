"""The matcher on one 5k-vertex FAUST_r pair, cold and warm, every refinement preset, with its peer.

    python benchmarks/bench_matcher.py --repeats 3

The model is ``Matcher.pretrained()`` (the shipped default, ``faust``) unless ``--checkpoint``
names another. Times are medians over ``--repeats`` after one warm-up call that holds the jit
compilations (reported apart as ``*_first_call_s``):

* ``cold_per_shape_s``: ``Matcher.prepare`` + descriptors of a shape never seen (an empty
  cache: eigenbasis, backbone operators, WKS, the axiomatic candidates' operators, network
  forward), per shape;
* ``warm_default_s``: ``match_prepared`` of the prepared pair with everything a plain
  ``Matcher.pretrained().match(a, b)`` does: the six network maps refined with the model's
  default preset (``guided``), the axiomatic candidates refined, the energies and the choice;
* ``warm_network_only_s``: the same without candidates (the preset alone);
* ``warm_raw_s``: the six raw point maps (no refinement);
* ``warm_paper_s``: the paper's ZoomOut 30 -> 100 on every vertex, step 1 (``--refinement paper``);
* ``warm_fast_s``: ``Matcher.FAST`` (ZoomOut on ``--fast_samples`` farthest-point samples, step 5);
* ``warm_default_sampled_s``: the default path with its refinement iterated on ``--guided_samples``
  farthest-point samples per shape (``RefineConfig.n_samples``; validation:
  ``refine_point10k_sub2000.md``), candidates included;
* the peer, ``pyfm_axiomatic_s``: pyFM 1.3's axiomatic pipeline on the same pair (its WKS
  descriptors, ``fit`` with the orientation term, ``zoomout_refine`` 30 -> 100) for the same six
  maps the matcher returns: the direct and the symmetric map both ways and both shapes'
  self-symmetries (its pipeline run from a and from b), with its pre-processing of both meshes in
  ``pyfm_process_s`` (pyFM is the test extra's ``pyfmaps``). The ratio divides like by like:
  six refined maps on each side.

Writes ``benchmarks/results/matcher.json``; the load average is recorded beside the times.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default="faust", help="a registered name or a checkpoint folder")
    ap.add_argument("--data_root", default=os.path.join(REPO, "..", "shared", "data", "FAUST_r"))
    ap.add_argument("--pair", default="tr_reg_080,tr_reg_081")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--fast_samples", type=int, default=2000)
    ap.add_argument("--guided_samples", type=int, default=2000)
    ap.add_argument("--no_peer", action="store_true", help="skip pyFM")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "matcher.json"))
    a = ap.parse_args()
    import jax

    from _common import run_info, write_result
    from dfmjax import cache
    from dfmjax.datasets import ShapeDataset
    from dfmjax.inference import Matcher
    from dfmjax.refine import PRESETS

    ds = ShapeDataset(a.data_root)
    names = a.pair.split(",")
    meshes = [ds.mesh(n) for n in names]
    default = Matcher.pretrained(a.checkpoint)
    res = {"command": "python benchmarks/bench_matcher.py " + " ".join(sys.argv[1:]), "checkpoint": a.checkpoint,
           "pair": names, "n_vertices": [m.n_vertices for m in meshes], "repeats": a.repeats,
           "refinement": dataclasses.asdict(default.refinement), "candidates": default.candidates is not None}

    def cold(mesh):
        cache.set_cache_dir(tempfile.mkdtemp(prefix="bench-matcher-"))  # nothing cached
        t0 = time.time()
        p = default.prepare(mesh)
        jax.block_until_ready(default.descriptors(p))
        return time.time() - t0

    res["cold_first_call_s"] = cold(meshes[0])  # holds the descriptor compilation
    times = [cold(meshes[i % 2]) for i in range(a.repeats)]
    res["cold_per_shape_s"], res["cold_all"] = statistics.median(times), times
    cache.set_cache_dir(tempfile.mkdtemp(prefix="bench-matcher-"))
    fast = dataclasses.replace(PRESETS["fast"], n_samples=a.fast_samples)
    network_only = Matcher.pretrained(a.checkpoint, candidates=None)
    variants = (("warm_default_s", default, True),
                ("warm_network_only_s", network_only, True),
                ("warm_raw_s", network_only, False),
                ("warm_paper_s", Matcher.pretrained(a.checkpoint, refinement=PRESETS["paper"], candidates=None), True),
                ("warm_fast_s", Matcher.pretrained(a.checkpoint, refinement=fast, candidates=None), True),
                ("warm_default_sampled_s", Matcher.pretrained(a.checkpoint, refinement=dataclasses.replace(
                    default.refinement, n_samples=a.guided_samples)), True))
    prepared = {}  # each matcher prepares what its refinement needs, once
    for key, m, refine in variants:
        if id(m) not in prepared:
            prepared[id(m)] = tuple(m.prepare(x) for x in meshes)
        pa, pb = prepared[id(m)]
        t0 = time.time()
        m.match_prepared(pa, pb, refine=refine)
        res[key[:-2] + "_first_call_s"] = time.time() - t0
        times = []
        for _ in range(a.repeats):
            t0 = time.time()
            r = m.match_prepared(pa, pb, refine=refine)
            times.append(time.time() - t0)
        res[key], res[key[:-2] + "_all"] = statistics.median(times), times
        if m is default:
            res["chosen"], res["confidence"] = r.chosen, r.confidence
    if not a.no_peer:
        from pyfm_peer import _pyfm_mesh, pyfm_maps

        paths = [ds.mesh_path(n) for n in names]
        t0 = time.time()
        pm = {p: _pyfm_mesh(p, 200) for p in paths}
        res["pyfm_process_s"] = time.time() - t0
        t0 = time.time()
        for src, tgt in (paths, paths[::-1]):  # six maps: a -> b, b -> a, self_a, self_b
            pyfm_maps(src, tgt, kinds=("direct", "symmetric", "self_symmetry"), meshes=pm)
        res["pyfm_maps"] = 6
        res["pyfm_axiomatic_s"] = time.time() - t0
        res["ratio_pyfm_over_default"] = res["pyfm_axiomatic_s"] / res["warm_default_s"]
        res["ratio_pyfm_over_default_sampled"] = res["pyfm_axiomatic_s"] / res["warm_default_sampled_s"]
    res["targets"] = {"warm_default_s": 60.0, "cold_per_shape_s": 15.0}
    res["info"] = run_info()
    write_result(a.out, res)
    print({k: round(v, 2) for k, v in res.items() if k.endswith("_s")})


if __name__ == "__main__":
    main()
