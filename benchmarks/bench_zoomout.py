"""ZoomOut (30 -> 100, step 1) on FAUST_r test pairs: dfmjax vs pyFM, same start, same run.

For each ordered pair (M, N) of FAUST_r test shapes (tr_reg_080..099) the direct
point map M -> N is refined from the SAME initial functional map C_NM by both
implementations with the same schedule:

* init: the ground-truth functional map at k = 20 (landmark least squares,
  docs/method.md §3), zero-padded to 30 x 30 -- a deliberately coarse start;
* pyFM: ``pyFM.refine.zoomout.zoomout_refine(C_NM, evects_N, evects_M, nit=70,
  step=1, A2=diag(mass_M), return_p2p=True)`` (what ``mesh_zoomout_refine`` does);
* ours: ``dfmjax.zoomout.zoomout(C_NM, evecs_N, evecs_M, k_end=100, step=1,
  mass_b=mass_M, mask_a=..., mask_b=...)`` on bases zero-padded to a common vertex
  count (one compilation for all pairs; compile time reported separately).

Both return ``p2p`` M -> N (pyFM: ``p2p_21`` with shape 1 = N). Errors are the
mean geodesic error x100 of that map against the direct ground truth
(:func:`dfmjax.metrics.map_error`, exact geodesics by default). For scale, a
numpy float32 matrix product 5000 x 100 x 5000 is timed next to every pair;
``matmul_rate_fraction`` = (nominal ZoomOut FLOPs / our time) / (that product's
FLOP/s). It is a reference rate on the same (shared) machine, not a peak: it is
not a roofline, and it can exceed 1 when the product is timed under more load.

    python benchmarks/bench_zoomout.py --n_pairs 20

Writes ``benchmarks/results/zoomout.json``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from _common import run_info, write_result  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import scipy.sparse as sp  # noqa: E402

from dfmjax.datasets import ShapeDataset  # noqa: E402
from dfmjax.geodesic import GeodesicDistances  # noqa: E402
from dfmjax.metrics import map_error  # noqa: E402
from dfmjax.pointmaps import p2p_from_fmap  # noqa: E402
from dfmjax.zoomout import zoomout, zoomout_flops  # noqa: E402


def benchmark_pairs(n_pairs: int):
    """Ordered pairs (M, N) of test shapes with few distinct targets N (geodesics are per target)."""
    shapes = [f"tr_reg_{i:03d}" for i in range(80, 100)]
    targets = shapes[::5]  # 080, 085, 090, 095
    pairs = []
    j = 0
    while len(pairs) < n_pairs:
        t = targets[j % len(targets)]
        others = [s for s in shapes if s != t]
        pairs.append((others[(7 * j + 3) % len(others)], t))
        j += 1
    return pairs


def cpu_s() -> float:
    """CPU seconds (user + system, all threads) used by this process so far."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def matmul_flops(reps: int = 5):
    """Best float32 numpy FLOP/s of a 5000 x 100 x 5000 product (now): (per wall second, per CPU second)."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((5000, 100)).astype(np.float32)
    b = rng.standard_normal((100, 5000)).astype(np.float32)
    a @ b
    best, best_cpu = np.inf, np.inf
    for _ in range(reps):
        t0, c0 = time.perf_counter(), cpu_s()
        a @ b
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, max(cpu_s() - c0, 1e-4))
    f = 2.0 * 5000 * 100 * 5000
    return f / best, f / best_cpu


def pad_rows(x, n):
    out = np.zeros((n,) + x.shape[1:], np.float32)
    out[: len(x)] = x
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data_root", default=os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))
    p.add_argument("--n_pairs", type=int, default=20)
    p.add_argument("--k_start", type=int, default=30)
    p.add_argument("--k_end", type=int, default=100)
    p.add_argument("--step", type=int, default=1)
    p.add_argument("--init_k", type=int, default=20, help="ground-truth map size used as the coarse start")
    p.add_argument("--geodesic", choices=("exact", "dijkstra"), default="exact")
    p.add_argument("--width_quantum", type=int, default=16)
    p.add_argument("--chunk", type=int, default=None)
    p.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "zoomout.json"))
    a = p.parse_args(argv)
    started = datetime.datetime.now().isoformat(timespec="seconds")
    t_start = time.time()

    ds = ShapeDataset(os.path.join(a.data_root, "FAUST_r"))
    pairs = benchmark_pairs(a.n_pairs)
    names = sorted({s for pr in pairs for s in pr})
    t0 = time.time()
    bases = {s: ds.basis(s, a.k_end) for s in names}
    basis_s = time.time() - t0
    n_pad = -(-max(b.evecs.shape[0] for b in bases.values()) // 16) * 16
    padded = {
        s: (
            jnp.asarray(pad_rows(b.evecs, n_pad)),
            jnp.asarray(pad_rows(b.mass, n_pad)),
            jnp.asarray(pad_rows(np.ones(len(b.mass)), n_pad)),
        )
        for s, b in bases.items()
    }
    t0 = time.time()
    geo = {t: GeodesicDistances(ds.mesh(t), mode=a.geodesic) for t in sorted({t for _, t in pairs})}
    for g in geo.values():
        g.pairwise(np.array([0]), np.array([1]))  # builds / loads the local matrix
    geo_s = time.time() - t0
    nit = (a.k_end - a.k_start) // a.step
    kw = dict(k_end=a.k_end, step=a.step, width_quantum=a.width_quantum)
    if a.chunk:
        kw["chunk"] = a.chunk

    def init_map(m, n):
        C = np.zeros((a.k_start, a.k_start))
        C[: a.init_k, : a.init_k] = ds.gt_fmap(n, m, "direct", a.init_k)  # C_NM: functions on N -> on M
        return C

    def ours(C0, m, n):
        ea, wa, ma = padded[n]
        eb, wb, mb = padded[m]
        C, p2p = zoomout(jnp.asarray(C0, jnp.float32), ea, eb, mass_b=wb, mask_a=ma, mask_b=mb, **kw)
        p2p.block_until_ready()
        return np.asarray(C), np.asarray(p2p)[: bases[m].evecs.shape[0]]

    def pyfm(C0, m, n):
        from pyFM.refine.zoomout import zoomout_refine

        C, p2p = zoomout_refine(
            C0, bases[n].evecs, bases[m].evecs, nit=nit, step=a.step, A2=sp.diags(bases[m].mass), return_p2p=True
        )
        return C, p2p

    # Compile once (all pairs share the padded shapes).
    t0 = time.time()
    ours(init_map(*pairs[0]), *pairs[0])
    compile_s = time.time() - t0

    rows = []
    for i, (m, n) in enumerate(pairs):
        C0 = init_map(m, n)
        gt = ds.ground_truth(m, n, "direct")
        mm, mm_cpu = matmul_flops()
        order = ("ours", "pyfm") if i % 2 == 0 else ("pyfm", "ours")
        res = {}
        load = os.getloadavg()[0]
        for who in order:
            t0, c0 = time.perf_counter(), cpu_s()
            res[who] = (ours if who == "ours" else pyfm)(C0, m, n)
            res[who + "_s"] = time.perf_counter() - t0
            res[who + "_cpu_s"] = cpu_s() - c0
        mm2, mm_cpu2 = matmul_flops()
        mm, mm_cpu = max(mm, mm2), max(mm_cpu, mm_cpu2)
        p2p0 = np.asarray(
            p2p_from_fmap(jnp.asarray(C0, jnp.float32), jnp.asarray(bases[n].evecs), jnp.asarray(bases[m].evecs))
        )
        n_a, n_b = bases[n].evecs.shape[0], bases[m].evecs.shape[0]
        flops = zoomout_flops(n_a, n_b, a.k_start, a.k_start, a.k_end, a.step)
        row = dict(
            src=m,
            tgt=n,
            ours_s=res["ours_s"],
            pyfm_s=res["pyfm_s"],
            speedup=res["pyfm_s"] / res["ours_s"],
            ours_cpu_s=res["ours_cpu_s"],
            pyfm_cpu_s=res["pyfm_cpu_s"],
            speedup_cpu_time=res["pyfm_cpu_s"] / res["ours_cpu_s"],
            matmul_gflops=mm / 1e9,
            matmul_gflops_per_cpu_s=mm_cpu / 1e9,
            ours_gflops=flops / res["ours_s"] / 1e9,
            ours_gflops_per_cpu_s=flops / res["ours_cpu_s"] / 1e9,
            matmul_rate_fraction=flops / res["ours_s"] / mm,
            matmul_rate_fraction_cpu_time=flops / res["ours_cpu_s"] / mm_cpu,
            load_average_1m=load,
            error_init=map_error(p2p0, gt, geo[n]),
            error_ours=map_error(res["ours"][1], gt, geo[n]),
            error_pyfm=map_error(res["pyfm"][1], gt, geo[n]),
            p2p_agreement=float((res["ours"][1] == res["pyfm"][1]).mean()),
            C_max_abs_diff=float(np.abs(res["ours"][0] - res["pyfm"][0]).max()),
        )
        rows.append(row)
        print(
            f"[{i + 1:2d}/{len(pairs)}] {m}->{n}  ours {row['ours_s']:.2f}s  pyFM {row['pyfm_s']:.2f}s  "
            f"x{row['speedup']:.2f} (cpu-time x{row['speedup_cpu_time']:.2f}, load {load:.1f})  vs matmul {row['matmul_rate_fraction']:.2f} ({row['ours_gflops']:.0f}/{row['matmul_gflops']:.0f} GF/s)  "
            f"err init {row['error_init']:.2f} ours {row['error_ours']:.3f} pyFM {row['error_pyfm']:.3f}  "
            f"agree {row['p2p_agreement']:.3f}",
            flush=True,
        )

    col = lambda k: np.array([r[k] for r in rows])  # noqa: E731
    res = dict(
        benchmark="zoomout",
        description=(
            "ZoomOut 30->100 step 1 on FAUST_r test pairs (direct map M->N), same initial map for both "
            "(ground-truth C at k=20 zero-padded to 30); pyFM 1.3.1 zoomout_refine with A2=mass vs "
            "dfmjax.zoomout.zoomout with mass_b (padded to a common vertex count, one compilation)"
        ),
        speedup_vs_pyfm=float(np.median(col("speedup"))),
        error_ours=float(col("error_ours").mean()),
        error_pyfm=float(col("error_pyfm").mean()),
        error_init=float(col("error_init").mean()),
        matmul_rate_fraction=float(np.median(col("matmul_rate_fraction"))),
        n_pairs=len(rows),
        speedup_vs_pyfm_cpu_time=float(np.median(col("speedup_cpu_time"))),
        matmul_rate_fraction_cpu_time=float(np.median(col("matmul_rate_fraction_cpu_time"))),
        load_average_1m_mean=float(col("load_average_1m").mean()),
        timing_note=(
            "wall-clock figures are only comparable when the machine is idle; load_average_1m (2 cores) "
            "records how busy it was; the *_cpu_time figures use process CPU seconds and are less load-sensitive"
        ),
        ours_s_median=float(np.median(col("ours_s"))),
        pyfm_s_median=float(np.median(col("pyfm_s"))),
        ours_gflops_median=float(np.median(col("ours_gflops"))),
        matmul_gflops_median=float(np.median(col("matmul_gflops"))),
        speedup_min=float(col("speedup").min()),
        speedup_max=float(col("speedup").max()),
        p2p_agreement_mean=float(col("p2p_agreement").mean()),
        flops_nominal_per_pair=zoomout_flops(5000, 5000, a.k_start, a.k_start, a.k_end, a.step),
        compile_s=compile_s,
        basis_s=basis_s,
        geodesic_setup_s=geo_s,
        geodesic_mode=a.geodesic,
        geodesic_note="exact (MMP, tvb-gdist)" if a.geodesic == "exact" else "APPROXIMATE: mesh-edge Dijkstra (~5% high)",
        settings=dict(
            k_start=a.k_start, k_end=a.k_end, step=a.step, init_k=a.init_k, width_quantum=a.width_quantum,
            chunk=a.chunk, n_pad=n_pad,
        ),
        pairs=rows,
        command=" ".join([os.path.basename(sys.executable)] + sys.argv),
        started=started,
        finished=datetime.datetime.now().isoformat(timespec="seconds"),
        wall_s=time.time() - t_start,
        **{k: v for k, v in run_info().items() if k in ("jax_version", "machine")},
        load_average_end=os.getloadavg(),
    )
    print(
        f"\nspeedup vs pyFM (median over {len(rows)} pairs): {res['speedup_vs_pyfm']:.2f}x   "
        f"fraction of matmul rate {res['matmul_rate_fraction']:.2f}   error ours {res['error_ours']:.3f}  "
        f"pyFM {res['error_pyfm']:.3f}  init {res['error_init']:.2f}  (x100, {a.geodesic} geodesics)"
    )
    return write_result(a.out, res)


if __name__ == "__main__":
    main()
