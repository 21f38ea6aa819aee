"""The matcher on one 5k-vertex FAUST_r pair: cold (new shapes) and warm (prepared shapes), by stage.

    python benchmarks/bench_matcher.py --checkpoint dfmjax/pretrained/faust --repeats 5

Stages, each timed on its own (medians over ``--repeats`` after one warm-up call, which
holds the jit compilation and is reported separately):

* ``cold_per_shape_s``: ``Matcher.prepare`` + ``descriptors`` of a shape never seen (an
  empty cache: eigenbasis, backbone operators, WKS, network forward), per shape;
* ``warm_raw_s``: ``match_prepared`` of the prepared pair, six raw point maps (the maps'
  solve and the spectral nearest neighbours);
* ``warm_zoomout_s``: the same with ZoomOut 30 -> 100 on all six maps (the paper's
  protocol: every vertex, step 1);
* ``warm_zoomout_fast_s``: the same with ``Matcher.FAST`` refinement (ZoomOut's
  iterations on ``--fast_samples`` farthest-point samples per shape, 5 eigenfunctions a
  step, the last point map on every vertex; its accuracy against the protocol on the
  validation split is in ``refine_ablation.md``, row ``sub2000_step5``).

Writes ``benchmarks/results/matcher.json``.
"""

from __future__ import annotations

import argparse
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
    ap.add_argument("--checkpoint", default=os.path.join(REPO, "dfmjax", "pretrained", "faust_wks"))
    ap.add_argument("--data_root", default=os.path.join(REPO, "..", "shared", "data", "FAUST_r"))
    ap.add_argument("--pair", default="tr_reg_080,tr_reg_081")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--fast_samples", type=int, default=2000)
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "matcher.json"))
    a = ap.parse_args()
    from dfmjax import cache

    import jax

    from _common import run_info, write_result
    from dfmjax.datasets import ShapeDataset
    from dfmjax.inference import Matcher

    ds = ShapeDataset(a.data_root)
    names = a.pair.split(",")
    meshes = [ds.mesh(n) for n in names]
    matcher = Matcher.from_checkpoint(a.checkpoint)

    def cold(mesh):
        cache.set_cache_dir(tempfile.mkdtemp(prefix="bench-matcher-"))  # nothing cached
        t0 = time.time()
        p = matcher.prepare(mesh)
        jax.block_until_ready(matcher.descriptors(p))
        return time.time() - t0, p

    first_cold, _ = cold(meshes[0])  # includes the descriptor compilation
    cold_times = []
    for i in range(a.repeats):
        dt, _ = cold(meshes[i % 2])
        cold_times.append(dt)
    pa, pb = matcher.prepare(meshes[0]), matcher.prepare(meshes[1])
    da, db = matcher.descriptors(pa), matcher.descriptors(pb)

    def warm(refine, m=matcher, p=(pa, pb)):
        t0 = time.time()
        m.match_prepared(*p, refine=refine, desc_a=da, desc_b=db)
        first = time.time() - t0
        ts = []
        for _ in range(a.repeats):
            t0 = time.time()
            m.match_prepared(*p, refine=refine, desc_a=da, desc_b=db)
            ts.append(time.time() - t0)
        return first, ts

    raw_first, raw = warm(False)
    zo_first, zo = warm(True)
    import dataclasses

    fast_cfg = dataclasses.replace(Matcher.FAST, n_samples=a.fast_samples)
    fast = Matcher(matcher.model, matcher.params, refinement=fast_cfg)
    fast_first, fast_zo = warm(True, fast, (fast.prepare(meshes[0]), fast.prepare(meshes[1])))
    res = dict(info=run_info(), checkpoint=os.path.relpath(os.path.abspath(a.checkpoint), REPO), pair=names,
               n_vertices=[m.n_vertices for m in meshes], repeats=a.repeats,
               cold_per_shape_s=round(statistics.median(cold_times), 3), cold_first_call_s=round(first_cold, 2),
               warm_raw_s=round(statistics.median(raw), 3), warm_raw_first_call_s=round(raw_first, 2),
               warm_zoomout_s=round(statistics.median(zo), 3), warm_zoomout_first_call_s=round(zo_first, 2),
               warm_zoomout_fast_s=round(statistics.median(fast_zo), 3), fast_samples=a.fast_samples,
               fast_step=fast_cfg.step,
               warm_zoomout_fast_first_call_s=round(fast_first, 2),
               all_times={"cold": cold_times, "warm_raw": raw, "warm_zoomout": zo, "warm_zoomout_fast": fast_zo},
               targets={"warm_raw_s": 1.0, "warm_zoomout_s": 3.0, "cold_per_shape_s": 10.0})
    print(f"cold {res['cold_per_shape_s']} s/shape, warm raw {res['warm_raw_s']} s, warm + ZoomOut "
          f"{res['warm_zoomout_s']} s, fast ZoomOut ({a.fast_samples} samples, step {fast_cfg.step}) {res['warm_zoomout_fast_s']} s "
          f"(first calls with compilation: {first_cold:.1f} / {raw_first:.1f} / "
          f"{zo_first:.1f} s); load {res['info']['load_average']}")
    write_result(a.out, res)


if __name__ == "__main__":
    main()
