"""Could an exact pruned nearest-neighbour search beat brute force inside ZoomOut at 100k vertices?

ZoomOut's cost at scale is its nearest-neighbour step (``dfmjax.zoomout``: brute force
over the spectral embedding, at about the machine's GEMM rate). pyFM's is too (scikit-learn
brute force above 8 dimensions), so ``zoomout_scale.json``'s ratio is a ratio of two
brute-force searches; issue 15 asks for 5x at 100k vertices. An exact search does fewer
flops only if cheap lower bounds exclude most reference points. This script measures the
two usual bounds on the real ZoomOut iterations (the setting of ``bench_zoomout_scale.py``:
tr_reg_080 -> tr_reg_081 subdivided ``s^2``-fold, ground-truth start at k = 20, 30 -> 100
by 10):

* **leaf bounds** (ball tree / cluster pruning): reference points in balanced leaves of
  ``--leaf`` points (recursive bisection of the first 20 eigenvectors); a leaf can hold the
  nearest neighbour of query ``y`` only if ``|y - c| - r < d*(y)`` (``c``, ``r``: its centre and
  radius in the current embedding, ``d*``: the true nearest distance). Reported: the median
  leaf radius against the median ``d*``, and the fraction of leaves each query must still open.
* **partial distances** (the first ``j`` embedding coordinates, a lower bound of the full
  distance): the fraction of reference points whose ``j``-coordinate distance is below
  ``d*(y)`` (those a two-pass search must finish), on ``--queries`` random query vertices.

Flop bound: a two-pass search costs at least ``j / k`` of the brute-force product plus
its candidates; ``best_flop_ratio_partial`` is that floor, taking the candidates as free,
summed over the schedule. Time bound: the first pass alone is the brute-force kernel on
``j`` columns, which still writes and reads the whole ``(n_a, chunk)`` distance block per
chunk; ``first_pass_over_brute_force`` times it against the full kernel at k = 100 (same
run, warm).

    python benchmarks/nn_pruning_bounds.py --factor 5     # 125k vertices, ~5 min

What came of it: neither bound here is tight enough, but the ball bound taken per group of
10 coordinates and summed is; that is the search ZoomOut uses from 15k vertices on
(:mod:`dfmjax.pruned_nn`; timings against brute force in ``zoomout_scale.json``).

Writes ``benchmarks/results/nn_pruning_bounds.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from _common import run_info, write_result  # noqa: E402
from _subdivide import subdivide  # noqa: E402


def balanced_leaves(x: np.ndarray, size: int) -> list:
    """Indices of ``x (n, d)`` split into leaves of at most ``size`` points by recursive median cuts
    along each part's principal direction (a balanced ball-tree partition)."""
    out, stack, rng = [], [np.arange(len(x))], np.random.default_rng(0)
    while stack:
        idx = stack.pop()
        if len(idx) <= size:
            out.append(idx)
            continue
        p = x[idx] - x[idx].mean(0)
        v = rng.standard_normal(p.shape[1])
        for _ in range(20):  # power iteration for the top principal direction
            v = p.T @ (p @ v)
            v /= np.linalg.norm(v)
        order = np.argsort(p @ v, kind="stable")
        stack += [idx[order[: len(idx) // 2]], idx[order[len(idx) // 2:]]]
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data_root", default=os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))
    p.add_argument("--factor", type=int, default=5, help="subdivision factor s (s^2 x FAUST_r's 5k vertices)")
    p.add_argument("--leaf", type=int, default=512, help="reference points per leaf")
    p.add_argument("--queries", type=int, default=300, help="random queries for the partial-distance counts")
    p.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "nn_pruning_bounds.json"))
    a = p.parse_args(argv)

    import jax.numpy as jnp

    from dfmjax.datasets import ShapeDataset
    from dfmjax.mesh import Mesh, normalize_area
    from dfmjax.pointmaps import fmap_from_p2p, nn_query
    from dfmjax.spectral import fmap_from_landmarks, laplacian_basis

    ds = ShapeDataset(os.path.join(a.data_root, "FAUST_r"))
    gt = ds.ground_truth("tr_reg_080", "tr_reg_081", "direct")
    meshes = [normalize_area(Mesh(*subdivide(m.vertices, m.faces, a.factor), f"{m.name}_s{a.factor}"))
              for m in (ds.mesh("tr_reg_080"), ds.mesh("tr_reg_081"))]
    ba, bb = (laplacian_basis(m, 100) for m in meshes)
    ea, eb, mb = ba.evecs[:, :100].astype(np.float32), bb.evecs[:, :100].astype(np.float32), bb.mass.astype(np.float32)
    C = np.zeros((100, 100), np.float32)
    C[:20, :20] = fmap_from_landmarks(ea[:, :20], eb[:, :20], gt.src, gt.tgt)
    leaves = balanced_leaves(ea[:, :20], a.leaf)
    queries = np.random.default_rng(0).choice(len(eb), a.queries, replace=False)
    rows = []
    for k in list(range(30, 100, 10)) + [100]:
        emb_a, q = ea[:, :k] @ C[:k, :k].T, eb[:, :k]  # p2p_ba: y of b -> nearest row of Phi_a C^T
        nn = np.asarray(nn_query(jnp.asarray(emb_a), jnp.asarray(q)))
        d2 = ((emb_a[nn] - q) ** 2).sum(1)
        cent = np.stack([emb_a[i].mean(0) for i in leaves])
        rad = np.array([np.sqrt(((emb_a[i] - c) ** 2).sum(1).max()) for i, c in zip(leaves, cent)])
        dq = np.sqrt(np.maximum((q[queries] ** 2).sum(1)[:, None] - 2 * q[queries] @ cent.T + (cent ** 2).sum(1), 0))
        open_frac = (np.maximum(dq - rad, 0) < np.sqrt(d2[queries])[:, None]).mean(1)
        partial = {}
        for j in (10, 20, 30):
            qj, aj = q[queries, :j], emb_a[:, :j]
            pd = (qj ** 2).sum(1)[:, None] - 2 * qj @ aj.T + (aj ** 2).sum(1)[None]  # (queries, n_a)
            partial[str(j)] = float(np.median((pd <= d2[queries, None]).mean(1)))
        rows.append(dict(k=k, median_nn_distance=float(np.sqrt(np.median(d2))), median_leaf_radius=float(np.median(rad)),
                         leaves_opened_median_fraction=float(np.median(open_frac)),
                         partial_candidates_median_fraction=partial))
        print(f"k={k}: nn distance {rows[-1]['median_nn_distance']:.2f}, leaf radius {rows[-1]['median_leaf_radius']:.2f}, "
              f"leaves opened {rows[-1]['leaves_opened_median_fraction']:.0%}, partial-distance candidates "
              + ", ".join(f"j={j} {v:.2%}" for j, v in partial.items()), flush=True)
        if k == 100:  # what the first pass alone costs: the same brute-force kernel on j columns
            timing = {}
            for j in (100, 10, 20, 30):
                xa, ya = jnp.asarray(emb_a[:, :j]), jnp.asarray(q[:, :j])
                nn_query(xa, ya).block_until_ready()  # compile
                t0 = time.perf_counter()
                nn_query(xa, ya).block_until_ready()
                timing[str(j)] = time.perf_counter() - t0
            print("nn_query at k=100 on the first j columns: "
                  + ", ".join(f"j={j} {t:.2f}s" for j, t in timing.items()), flush=True)
        if k < 100:  # the next ZoomOut map, refitted as dfmjax.zoomout does (mass-weighted)
            C = np.zeros((100, 100), np.float32)
            C[: k + 10, : k + 10] = fmap_from_p2p(jnp.asarray(nn), ea[:, : k + 10], eb[:, : k + 10], mb)
    ks = [r["k"] for r in rows]
    best = {str(j): float(sum(min(j, k) for k in ks) / sum(ks)) for j in (10, 20, 30)}
    res = dict(benchmark="nn_pruning_bounds", n_a=len(ea), n_b=len(eb), leaf=a.leaf, n_leaves=len(leaves),
               queries=a.queries, rows=rows, best_flop_ratio_partial=best,
               best_speedup_partial={j: 1.0 / v for j, v in best.items()},
               nn_query_s_at_k100_on_first_j_columns=timing,
               first_pass_over_brute_force={j: timing[j] / timing["100"] for j in ("10", "20", "30")},
               command=" ".join(["python"] + sys.argv), **{k: v for k, v in run_info().items() if k == "machine"})
    write_result(a.out, res)
    print("floor of a two-pass search's flops vs brute force (candidates free): "
          + ", ".join(f"j={j} {v:.2f} ({1 / v:.1f}x)" for j, v in best.items()))
    return res


if __name__ == "__main__":
    main()
