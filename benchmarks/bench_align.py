"""Cost of the test-time rotation search (dfmjax.alignment) on 5k-vertex FAUST_r shapes.

    python benchmarks/bench_align.py --checkpoint dfmjax/pretrained/faust_xyz

Two test shapes (tr_reg_081, tr_reg_082), each under a fixed random rotation, are rotated
into the frame of the reference tr_reg_000 (a training shape) with the default
:class:`dfmjax.alignment.AlignConfig` (the global round of 25 candidates, then 8 local
rounds of 25). Times: ``prepare_s`` (pre-processing the three shapes with a cold cache:
eigenbases, operators, orientation tensors), ``first_search_s`` (the first shape's search,
the scorer's compilation included), ``search_s`` (the second shape's, compiled),
``round_s`` (one round of 25 candidates, compiled: ``search_s / 9``). The peer in the same
run is the warm raw match of the pair (``Matcher.match_prepared`` without refinement, six
maps), so the search is also stated as a ratio to it, since the machine's speed drifts with
its load (recorded). ``angle_deg``: the angle between each rotation found and the inverse of
the one applied (a check, not a cost).

Writes ``benchmarks/results/align.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default="dfmjax/pretrained/faust_xyz")
    ap.add_argument("--data_root", default=os.path.join(REPO, "..", "shared", "data", "FAUST_r"))
    ap.add_argument("--reference", default="tr_reg_000")
    ap.add_argument("--shapes", default="tr_reg_081,tr_reg_082")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "align.json"))
    args = ap.parse_args()

    from dfmjax import cache

    cache.set_cache_dir(tempfile.mkdtemp(prefix="bench-align-"))  # cold: preparation is part of the cost
    import jax
    import jax.numpy as jnp
    import numpy as np
    from scipy.spatial.transform import Rotation

    from _common import run_info, write_result
    from dfmjax.alignment import AlignConfig, _features, rotate_mesh, search_rotation
    from dfmjax.batching import bank_from_meshes
    from dfmjax.checkpoint import load_params
    from dfmjax.datasets import ShapeDataset
    from dfmjax.inference import Matcher
    from dfmjax.unsupervised import orientation_tensor

    cfg, params, step = load_params(args.checkpoint)
    ds = ShapeDataset(args.data_root)
    names = args.shapes.split(",")
    if len(names) != 2:
        raise SystemExit("--shapes: two shape names, comma-separated")
    rots = [Rotation.random(random_state=i).as_matrix() for i in range(len(names))]
    meshes = [rotate_mesh(ds.mesh(n), q) for n, q in zip(names, rots)]
    ref_mesh = ds.mesh(args.reference)
    t0 = time.time()
    bank = bank_from_meshes([ref_mesh, *meshes], cfg.model, orient_fn=orientation_tensor)
    prepare_s = time.time() - t0
    recs = {k: jnp.asarray(v) for k, v in bank.records.items()}
    one = lambda i: {k: v[i] for k, v in recs.items()}  # noqa: E731
    ref = one(0)
    acfg = AlignConfig()
    times, found = [], []
    for i in (1, 2):
        t0 = time.time()
        feats = _features(cfg.model)(params, ref)
        found.append(search_rotation(cfg.model, params, one(i), ref, acfg, ref_feats=feats))
        times.append(time.time() - t0)
    angles = [float(np.degrees(Rotation.from_matrix(a.rotation @ q).magnitude())) for a, q in zip(found, rots)]

    # peer: the warm raw six-map match of the pair
    m = Matcher(cfg.model, params)
    pa, pb = m.prepare(meshes[0]), m.prepare(meshes[1])
    m.match_prepared(pa, pb, refine=False)
    reps = []
    for _ in range(5):
        t0 = time.time()
        m.match_prepared(pa, pb, refine=False)
        reps.append(time.time() - t0)
    match_s = float(np.median(reps))
    n_rounds = 1 + len(acfg.rounds_deg)
    res = dict(
        info=run_info(), checkpoint=os.path.relpath(os.path.abspath(args.checkpoint), REPO), checkpoint_step=step,
        reference=args.reference, shapes=names, n_vertices=[mm.n_vertices for mm in meshes],
        rounds=n_rounds, candidates_per_round=25, prepare_s=round(prepare_s, 2),
        first_search_s=round(times[0], 2), search_s=round(times[1], 2), round_s=round(times[1] / n_rounds, 3),
        warm_raw_match_s=round(match_s, 3), search_over_raw_match=round(times[1] / match_s, 1),
        angle_deg=[round(a, 1) for a in angles], loss=[round(a.loss, 4) for a in found],
        loss_identity=[round(a.loss_identity, 4) for a in found],
    )
    print(f"prepare {prepare_s:.1f} s; search: first {times[0]:.1f} s (compile included), then {times[1]:.1f} s "
          f"({res['round_s']} s a round of 25) = {res['search_over_raw_match']}x a warm raw match ({match_s:.2f} s); "
          f"angles {res['angle_deg']} deg; load {res['info']['load_average']}")
    write_result(args.out, res)


if __name__ == "__main__":
    main()
