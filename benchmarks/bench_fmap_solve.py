"""Six-map solve throughput: jit+vmap over pairs vs numpy, batched and as a loop over rows.

All three solve the same problems (docs/method.md §3: six maps per pair, each
row of each map one ``k x k`` system) in float32, in the same run, interleaved.
The headline ratio (``speedup``) is against the strongest numpy version: every
row of every pair of the batch as ONE stacked ``np.linalg.solve`` per map
(LAPACK in a C loop, no Python loop). ``speedup_vs_numpy_row_loop`` is against a
Python loop over pairs and rows (what a straightforward port does). Writes
``benchmarks/results/fmap_solve.json``.

    python benchmarks/bench_fmap_solve.py --k 30 --dim 128 --batch 4 --batch 32
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from _common import run_info, write_result  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from dfmjax.fmaps import SixMaps, six_fmaps  # noqa: E402


def _six_maps(solve, F1, F2, G1, G2, ev_m, ev_n):
    """The six maps of a pair (docs/method.md §3) from a per-map ``solve(X, Y, evals_src, evals_tgt)``.

    Descriptors are concatenated on their last (channel) axis, so the same assembly
    serves one pair (``(k, D)`` arrays) and a batch of pairs (``(B, k, D)``)."""
    cat = lambda xs: np.concatenate(xs, -1)  # noqa: E731
    xm, xn = cat([F1, F2]), cat([G1, G2])
    return SixMaps(
        solve(xm, xn, ev_m, ev_n),
        solve(xn, xm, ev_n, ev_m),
        solve(xm, cat([G2, G1]), ev_m, ev_n),
        solve(xn, cat([F2, F1]), ev_n, ev_m),
        solve(xm, cat([F2, F1]), ev_m, ev_m),
        solve(xn, cat([G2, G1]), ev_n, ev_n),
    )


def numpy_six_maps(F1, F2, G1, G2, ev_m, ev_n, lam):
    """Reference: for each of the six maps, a Python loop over rows with np.linalg.solve."""

    def solve(X, Y, es, et):
        C = np.zeros((Y.shape[0], X.shape[0]), X.dtype)
        XXt = X @ X.T
        for i in range(Y.shape[0]):
            A = XXt + lam * np.diag((et[i] - es) ** 2)
            C[i] = np.linalg.solve(A, X @ Y[i])
        return C

    return _six_maps(solve, F1, F2, G1, G2, ev_m, ev_n)


def numpy_six_maps_batched(F1, F2, G1, G2, ev_m, ev_n, lam):
    """Reference, batched: the same six maps for ``B`` pairs at once (inputs with a leading ``B``),
    each map one ``np.linalg.solve`` over a ``(B, k, k, k)`` stack of row systems."""

    def solve(X, Y, es, et):  # X (B, k, D), Y (B, k', D), es (B, k), et (B, k')
        k = X.shape[1]
        XXt = X @ X.transpose(0, 2, 1)  # (B, k, k)
        dmu = (et[:, :, None] - es[:, None, :]) ** 2  # (B, k', k): row i's penalty on column j
        A = XXt[:, None] + lam * (np.eye(k, dtype=X.dtype) * dmu[:, :, None, :])  # (B, k', k, k)
        rhs = np.einsum("bjd,bid->bij", X, Y)  # (B, k', k): X @ Y[i]
        return np.linalg.solve(A, rhs[..., None])[..., 0]

    return _six_maps(solve, F1, F2, G1, G2, ev_m, ev_n)


def timeit(fn, reps):
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.min(ts))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--k", type=int, default=30, help="spectral size")
    p.add_argument("--dim", type=int, default=128, help="descriptor channels per branch (D)")
    p.add_argument("--batch", type=int, action="append", help="pairs per batched call (repeatable)")
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--lam", type=float, default=1e-3)
    p.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "fmap_solve.json"))
    a = p.parse_args(argv)
    batches = a.batch or [4, 32]
    rng = np.random.default_rng(0)
    k, D = a.k, a.dim
    results = []
    for B in batches:
        F1, F2, G1, G2 = [rng.standard_normal((B, k, D)).astype(np.float32) for _ in range(4)]
        ev_m = np.sort(rng.uniform(0, 60, (B, k)), axis=1).astype(np.float32)
        ev_n = np.sort(rng.uniform(0, 60, (B, k)), axis=1).astype(np.float32)
        fn = jax.jit(jax.vmap(six_fmaps, in_axes=(0, 0, 0, 0, 0, 0, None)), static_argnums=6)
        args = [jnp.asarray(x) for x in (F1, F2, G1, G2, ev_m, ev_n)]
        t0 = time.perf_counter()
        out = fn(*args, a.lam)
        jax.block_until_ready(out)
        compile_s = time.perf_counter() - t0

        def run_jax():
            jax.block_until_ready(fn(*args, a.lam))

        def run_np():
            return [numpy_six_maps(F1[b], F2[b], G1[b], G2[b], ev_m[b], ev_n[b], a.lam) for b in range(B)]

        def run_np_batched():
            return numpy_six_maps_batched(F1, F2, G1, G2, ev_m, ev_n, a.lam)

        ref = run_np()
        ref_b = run_np_batched()

        def rel(x, y):
            return float(np.abs(x - y).max() / max(1.0, np.abs(y).max()))

        err = max(rel(np.asarray(getattr(out, f))[b], getattr(ref[b], f)) for b in range(B) for f in SixMaps._fields)
        err_b = max(rel(getattr(ref_b, f)[b], getattr(ref[b], f)) for b in range(B) for f in SixMaps._fields)
        # Interleave the three so that machine load affects them alike.
        tj, tn, tb = [], [], []
        for _ in range(a.reps):
            tj.append(timeit(run_jax, 1)[0])
            tb.append(timeit(run_np_batched, 1)[0])
            tn.append(timeit(run_np, 1)[0])
        tj_med, tn_med, tb_med = float(np.median(tj)), float(np.median(tn)), float(np.median(tb))
        row = dict(
            batch=B,
            jax_s_per_call=tj_med,
            numpy_batched_s_per_call=tb_med,
            numpy_row_loop_s_per_call=tn_med,
            jax_pairs_per_s=B / tj_med,
            numpy_batched_pairs_per_s=B / tb_med,
            numpy_row_loop_pairs_per_s=B / tn_med,
            speedup=tb_med / tj_med,
            speedup_vs_numpy_row_loop=tn_med / tj_med,
            jax_compile_s=compile_s,
            max_rel_diff=err,
            numpy_batched_max_rel_diff=err_b,
        )
        results.append(row)
        print(
            f"B={B:3d}  jax {B / tj_med:9.1f} pairs/s  numpy batched {B / tb_med:8.1f} pairs/s ({tb_med / tj_med:5.1f}x)  "
            f"numpy row loop {B / tn_med:8.1f} pairs/s ({tn_med / tj_med:5.1f}x)  "
            f"(compile {compile_s:.2f}s, max rel diff {err:.1e} / {err_b:.1e})"
        )
    res = dict(
        benchmark="fmap_solve",
        description=("six regularised maps per pair (k x k per-row solves), float32: jit+vmap over pairs vs numpy "
                     "batched (one stacked np.linalg.solve per map; the 'speedup') and a numpy loop over rows"),
        k=k,
        descriptor_dim=D,
        lam=a.lam,
        results=results,
        speedup=results[-1]["speedup"],
        speedup_vs_numpy_row_loop=results[-1]["speedup_vs_numpy_row_loop"],
        pairs_per_s=results[-1]["jax_pairs_per_s"],
        command=" ".join([os.path.basename(sys.executable)] + sys.argv),
        timestamp=datetime.datetime.now().isoformat(timespec="seconds"),
        **{k: v for k, v in run_info().items() if k in ("jax_version", "machine")},
        load_average=os.getloadavg(),
    )
    return write_result(a.out, res)


if __name__ == "__main__":
    main()
