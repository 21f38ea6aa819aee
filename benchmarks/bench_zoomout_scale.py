"""ZoomOut 30 -> 100 from 5k to 125k vertices: dfmjax against pyFM, time and peak memory, same run.

Meshes: two FAUST_r shapes (a = tr_reg_080, b = tr_reg_081), each split
uniformly by a factor ``s`` (:func:`_subdivide.subdivide`: every triangle into
``s^2``, geometry unchanged, the input vertices first), so ``s = 1, 2, 3, 4, 5``
gives about 5k, 20k, 45k, 80k and 125k vertices; then rescaled to unit area and given
their first 100 Laplace-Beltrami eigenpairs (:func:`dfmjax.spectral.laplacian_basis`,
cached on disk by content; computed in this parent process, not timed).

The same work on both sides, from the same start:

* start: the ground-truth direct map a -> b at k = 20 (least squares on the
  FAUST_r landmarks, which keep their indices), zero-padded to 30 x 30;
* ours: :func:`dfmjax.zoomout.zoomout` ``(C_ab, evecs_a, evecs_b, mass_b=...,
  k_end=100, step)``, compiled ahead of time so that the compilation is timed
  apart (``ours_compile_s``) from the run (``ours_s``), with its default
  nearest-neighbour search (``nn="auto"``: branch and bound over spatial tiles,
  :mod:`dfmjax.pruned_nn`, from ``PRUNED_MIN_VERTICES`` on; the row's ``nn``);
* ours, brute force: the same with ``nn="brute"`` (every distance computed, the
  search before the pruned one): ``ours_brute_s`` and ``speedup_vs_brute``;
* pyFM: ``pyFM.refine.zoomout.zoomout_refine(C_ab, evecs_a, evecs_b, nit, step,
  A2=diag(mass_b), return_p2p=True)`` (its brute-force scikit-learn
  nearest-neighbour backend, which it picks above 8 dimensions);
* both return ``p2p_ba`` (b -> a) and the final 100 x 100 map; the JSON gives
  their agreement and, as a check that the refinement works at every size, the
  mean Euclidean error (x100, unit area) of ``p2p_ba`` at b's ground-truth
  landmarks (not the geodesic metric of the tables).

Each implementation runs in a CHILD process of its own (this script with
``--child``), so its peak resident memory (``VmHWM``: the interpreter, its
libraries, the bases and the run) is its alone; pyFM's child is stopped at
``--pyfm_timeout`` seconds, recorded as ``pyfm_s: null`` with the limit.
``step`` defaults to 10 (7 iterations, as bench_zoomout_memory.py; ``--step 1``
is the paper's schedule, about 9x longer on both sides: at 125k vertices that
would be hours for pyFM).

    python benchmarks/bench_zoomout_scale.py                 # s = 1 2 3 4 5, ~40 min
    python benchmarks/bench_zoomout_scale.py --factors 1 2   # a quick look

Writes ``benchmarks/results/zoomout_scale.json`` after every size.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from _common import peak_rss_gb, run_info, write_result  # noqa: E402
from _subdivide import subdivide  # noqa: E402


def _child(who: str, npz: str, out: str, k_end: int, step: int, chunk: int) -> None:
    """Run one implementation on the arrays in ``npz``; write timings, RSS and the result to ``out``."""
    d = np.load(npz)
    C0, ea, eb, mb = d["C0"], d["evecs_a"], d["evecs_b"], d["mass_b"]
    nit = -(-(k_end - C0.shape[0]) // step)
    rec = {}
    if who in ("ours", "ours_brute"):
        import jax.numpy as jnp

        from dfmjax.pruned_nn import resolve_nn
        from dfmjax.zoomout import _zoomout_jit  # the jitted body of zoomout(), for an AOT split

        args = (jnp.asarray(C0, jnp.float32), jnp.asarray(ea, jnp.float32), jnp.asarray(eb, jnp.float32),
                jnp.asarray(mb, jnp.float32), None, None)
        rec["nn"] = "brute" if who == "ours_brute" else resolve_nn("auto", len(ea), len(eb))
        kw = dict(k_end=k_end, step=step, chunk=chunk, width_quantum=16, nn=rec["nn"])
        t0 = time.perf_counter()
        compiled = _zoomout_jit.lower(*args, **kw).compile()
        rec["compile_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        C, p2p = compiled(*args)
        p2p.block_until_ready()
        rec["run_s"] = time.perf_counter() - t0
    else:
        import scipy.sparse as sp
        from pyFM.refine.zoomout import zoomout_refine

        t0 = time.perf_counter()
        C, p2p = zoomout_refine(C0, ea, eb, nit=nit, step=step, A2=sp.diags(mb), return_p2p=True, verbose=False)
        rec["run_s"] = time.perf_counter() - t0
    rec["peak_rss_gb"] = peak_rss_gb()
    np.savez(out + ".npz", C=np.asarray(C), p2p=np.asarray(p2p))
    with open(out, "w") as fh:
        json.dump(rec, fh)


def _run_child(who, npz, tmp, a, timeout):
    out = os.path.join(tmp, f"{who}.json")
    cmd = [sys.executable, os.path.abspath(__file__), "--child", who, "--npz", npz, "--child_out", out,
           "--k_end", str(a.k_end), "--step", str(a.step), "--chunk", str(a.chunk)]
    t0 = time.perf_counter()
    try:
        subprocess.run(cmd, check=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None, time.perf_counter() - t0
    with open(out) as fh:
        rec = json.load(fh)
    res = np.load(out + ".npz")
    rec["C"], rec["p2p"] = res["C"], res["p2p"]
    return rec, time.perf_counter() - t0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data_root", default=os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))
    p.add_argument("--shapes", nargs=2, default=["tr_reg_080", "tr_reg_081"], help="FAUST_r shapes a and b")
    p.add_argument("--factors", nargs="+", type=int, default=[1, 2, 3, 4, 5], help="subdivision factors s (s^2 x vertices)")
    p.add_argument("--k_start", type=int, default=30)
    p.add_argument("--k_end", type=int, default=100)
    p.add_argument("--step", type=int, default=10)
    p.add_argument("--init_k", type=int, default=20, help="ground-truth map size used as the start")
    p.add_argument("--chunk", type=int, default=None, help="our NN queries per chunk (default: DEFAULT_CHUNK)")
    p.add_argument("--pyfm_timeout", type=float, default=1800.0, help="seconds after which pyFM's child is stopped")
    p.add_argument("--skip_pyfm", action="store_true", help="time ours only")
    p.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "zoomout_scale.json"))
    # Child mode (internal).
    p.add_argument("--child", choices=("ours", "ours_brute", "pyfm"), help=argparse.SUPPRESS)
    p.add_argument("--npz", help=argparse.SUPPRESS)
    p.add_argument("--child_out", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.chunk is None:
        from dfmjax.pointmaps import DEFAULT_CHUNK

        a.chunk = DEFAULT_CHUNK
    if a.child:
        return _child(a.child, a.npz, a.child_out, a.k_end, a.step, a.chunk)
    if a.step < 1 or a.k_start > a.k_end or a.init_k > a.k_start or min(a.factors) < 1:
        p.error("need step >= 1, init_k <= k_start <= k_end and factors >= 1")

    from dfmjax.datasets import ShapeDataset
    from dfmjax.mesh import Mesh, normalize_area
    from dfmjax.spectral import fmap_from_landmarks, laplacian_basis
    from dfmjax.zoomout import zoomout_flops

    started = datetime.datetime.now().isoformat(timespec="seconds")
    t_all = time.time()
    ds = ShapeDataset(os.path.join(a.data_root, "FAUST_r"))
    sa, sb = a.shapes
    m_a, m_b = ds.mesh(sa), ds.mesh(sb)
    gt_ab = ds.ground_truth(sa, sb, "direct")  # landmarks of a -> b (input vertex indices)
    gt_ba = ds.ground_truth(sb, sa, "direct")
    nit = -(-(a.k_end - a.k_start) // a.step)
    rows = []
    res = dict(
        benchmark="zoomout_scale",
        description=(
            f"ZoomOut {a.k_start}->{a.k_end} step {a.step} ({nit} iterations + the final point map) between "
            f"{sa} and {sb} subdivided s^2-fold, from the ground-truth map at k={a.init_k}; dfmjax.zoomout "
            "(AOT-compiled, compile timed apart; its default search, and brute force) vs pyFM zoomout_refine "
            "with A2=mass, each in its own child process (peak RSS = that process's own VmHWM)"
        ),
        settings=dict(shapes=a.shapes, factors=a.factors, k_start=a.k_start, k_end=a.k_end, step=a.step,
                      init_k=a.init_k, chunk=a.chunk, pyfm_timeout_s=a.pyfm_timeout),
        rows=rows,
        target=dict(n_vertices_at_least=100_000, speedup_vs_pyfm=5.0, peak_rss_gb=4.0),
        timing_note=("single runs on a 2-core machine; load_average_1m is recorded per row. ours_s excludes the "
                     "one compilation (ours_compile_s); speedup_vs_pyfm_incl_compile includes it"),
        command=" ".join([os.path.basename(sys.executable)] + sys.argv),
        started=started,
        **{k: v for k, v in run_info().items() if k in ("jax_version", "machine")},
    )
    with tempfile.TemporaryDirectory(prefix="zoomout_scale_") as tmp:
        for s in a.factors:
            t0 = time.time()
            meshes = [normalize_area(Mesh(*subdivide(m.vertices, m.faces, s), f"{m.name}_s{s}")) for m in (m_a, m_b)]
            bases = [laplacian_basis(m, a.k_end) for m in meshes]
            basis_s = time.time() - t0
            ba, bb = bases
            C0 = np.zeros((a.k_start, a.k_start))
            C0[: a.init_k, : a.init_k] = fmap_from_landmarks(ba.evecs[:, : a.init_k], bb.evecs[:, : a.init_k], gt_ab.src, gt_ab.tgt)
            npz = os.path.join(tmp, f"s{s}.npz")
            np.savez(npz, C0=C0.astype(np.float32), evecs_a=ba.evecs[:, : a.k_end].astype(np.float32),
                     evecs_b=bb.evecs[:, : a.k_end].astype(np.float32), mass_b=bb.mass.astype(np.float32))
            n_a, n_b = ba.evecs.shape[0], bb.evecs.shape[0]
            print(f"s={s}: {n_a} / {n_b} vertices, bases {basis_s:.1f}s", flush=True)
            load = os.getloadavg()[0]
            ours, ours_wall = _run_child("ours", npz, tmp, a, None)
            print(f"  ours ({ours['nn']}) {ours['run_s']:.1f}s (+ compile {ours['compile_s']:.1f}s), "
                  f"peak {ours['peak_rss_gb']:.2f} GB", flush=True)
            brute = ours if ours["nn"] == "brute" else _run_child("ours_brute", npz, tmp, a, None)[0]
            print(f"  ours (brute) {brute['run_s']:.1f}s, peak {brute['peak_rss_gb']:.2f} GB", flush=True)
            pyfm, pyfm_wall = (None, None) if a.skip_pyfm else _run_child("pyfm", npz, tmp, a, a.pyfm_timeout)
            if pyfm is not None:
                print(f"  pyFM {pyfm['run_s']:.1f}s, peak {pyfm['peak_rss_gb']:.2f} GB", flush=True)
            elif not a.skip_pyfm:
                print(f"  pyFM stopped at {a.pyfm_timeout:.0f}s", flush=True)
            va = meshes[0].vertices

            def lm_error(p2p_ba):
                return float(np.linalg.norm(va[p2p_ba[gt_ba.src]] - va[gt_ba.tgt], axis=1).mean() * 100)

            flops = zoomout_flops(n_a, n_b, a.k_start, a.k_start, a.k_end, a.step)
            row = dict(
                factor=s, n_vertices=int(max(n_a, n_b)), n_a=int(n_a), n_b=int(n_b),
                nn=ours["nn"], ours_s=ours["run_s"], ours_compile_s=ours["compile_s"],
                ours_brute_s=brute["run_s"], speedup_vs_brute=brute["run_s"] / ours["run_s"],
                brute_p2p_agreement=float((ours["p2p"] == brute["p2p"]).mean()),
                landmark_euclidean_error_x100_brute=lm_error(brute["p2p"]),
                pyfm_s=None if pyfm is None else pyfm["run_s"],
                pyfm_stopped_at_s=None if (pyfm is not None or a.skip_pyfm) else a.pyfm_timeout,
                speedup_vs_pyfm=None if pyfm is None else pyfm["run_s"] / ours["run_s"],
                speedup_vs_pyfm_incl_compile=None if pyfm is None else pyfm["run_s"] / (ours["run_s"] + ours["compile_s"]),
                speedup_at_least=None if (pyfm is not None or a.skip_pyfm) else a.pyfm_timeout / ours["run_s"],
                peak_rss_gb=ours["peak_rss_gb"],
                pyfm_peak_rss_gb=None if pyfm is None else pyfm["peak_rss_gb"],
                ours_gflops=flops / ours["run_s"] / 1e9,
                flops_nominal=flops,
                landmark_euclidean_error_x100=dict(
                    ours=lm_error(ours["p2p"]), pyfm=None if pyfm is None else lm_error(pyfm["p2p"])),
                p2p_agreement=None if pyfm is None else float((ours["p2p"] == pyfm["p2p"]).mean()),
                C_max_abs_diff=None if pyfm is None else float(np.abs(ours["C"] - pyfm["C"]).max()),
                basis_s=basis_s, child_wall_s=dict(ours=ours_wall, pyfm=pyfm_wall),
                load_average_1m=load,
            )
            rows.append(row)
            big = [r for r in rows if r["n_vertices"] >= 100_000]
            res["finished"] = datetime.datetime.now().isoformat(timespec="seconds")
            res["wall_s"] = time.time() - t_all
            if big:
                r = big[-1]
                sp_ = r["speedup_vs_pyfm"] if r["speedup_vs_pyfm"] is not None else r["speedup_at_least"]
                res["target_met"] = dict(speedup=None if sp_ is None else bool(sp_ >= 5.0),
                                         memory=bool(r["peak_rss_gb"] < 4.0))
            write_result(a.out, res)
    return res


if __name__ == "__main__":
    main()
