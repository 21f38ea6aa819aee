"""Peak memory of ZoomOut on two ~45k-vertex meshes (FAUST_r shapes, each triangle split in 9).

The two shapes are refined by edge trisection (every edge cut in three, one
new vertex per face: 5,000 -> ~45,000 vertices, geometry unchanged), their
k = 100 bases are computed with :func:`dfmjax.spectral.laplacian_basis` in a
CHILD process, bypassing the on-disk cache so that a real eigensolve is measured
(the eigensolver's memory is reported separately), then this process receives
them and runs :func:`dfmjax.zoomout.zoomout` from the identity map at k_start.
Peak resident memory is each process's own ``VmHWM`` (this process, which also
holds JAX and the bases; the child: the two eigensolves, one after the other).

The nearest-neighbour search is chunked, so the peak does not depend on the
number of iterations; by default the schedule is 30 -> 100 in steps of 10 to
keep the run short (``--step 1`` runs the full schedule; it takes ~10x longer).

    python benchmarks/bench_zoomout_memory.py

Writes ``benchmarks/results/zoomout_memory.json``. The two eigensolves take about a
minute each on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import datetime
import json
import multiprocessing as mp
import os
import platform
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from _common import peak_rss_gb, run_info, write_result  # noqa: E402
from _subdivide import subdivide  # noqa: E402


def _refined_mesh(path: str, name: str):
    from dfmjax.mesh import Mesh, load_mesh, normalize_area

    m = load_mesh(path)
    v, f = subdivide(m.vertices, m.faces, 3)  # edge trisection: 1 -> 9 triangles
    return normalize_area(Mesh(v, f, name + "_x9"))


def _basis_child(args):
    """Eigensolve one refined shape, uncached: (seconds, the Basis, this child's peak RSS in GB)."""
    path, name, k = args
    from dfmjax.spectral import laplacian_basis

    t0 = time.time()
    b = laplacian_basis(_refined_mesh(path, name), k, use_cache=False)
    return time.time() - t0, b, peak_rss_gb()


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data_root", default=os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))
    p.add_argument("--shapes", nargs=2, default=["tr_reg_080", "tr_reg_081"])
    p.add_argument("--k_start", type=int, default=30)
    p.add_argument("--k_end", type=int, default=100)
    p.add_argument("--step", type=int, default=10)
    p.add_argument("--chunk", type=int, default=None, help="NN queries per chunk (default: dfmjax.pointmaps.DEFAULT_CHUNK)")
    p.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "zoomout_memory.json"))
    a = p.parse_args(argv)
    started = datetime.datetime.now().isoformat(timespec="seconds")
    t_all = time.time()
    d = os.path.join(a.data_root, "FAUST_r", "vtx_5k")
    paths = [os.path.join(d, s + ".off") for s in a.shapes]

    # 1. Eigensolves in a child process (one after the other), not read from the cache.
    t0 = time.time()
    with mp.get_context("spawn").Pool(1) as pool:
        child = pool.map(_basis_child, [(pth, s, a.k_end) for pth, s in zip(paths, a.shapes)])
    basis_s = time.time() - t0
    child_rss = max(c[2] for c in child) * 1024.0
    print(f"bases: {[c[1].evecs.shape[0] for c in child]} vertices, {basis_s:.1f}s, child peak RSS {child_rss:.0f} MB",
          flush=True)

    # 2. This process: JAX + cached bases + ZoomOut.
    import jax
    import jax.numpy as jnp

    from dfmjax.pointmaps import DEFAULT_CHUNK
    from dfmjax.zoomout import zoomout, zoomout_flops

    if a.chunk is None:
        a.chunk = DEFAULT_CHUNK
    ba, bb = [c[1] for c in child]
    eig_s = [c[0] for c in child]
    del child
    rss_before = peak_rss_gb() * 1024.0
    C0 = jnp.eye(a.k_start, dtype=jnp.float32)
    ea, eb, mb = jnp.asarray(ba.evecs, jnp.float32), jnp.asarray(bb.evecs, jnp.float32), jnp.asarray(bb.mass, jnp.float32)
    t0 = time.time()
    C, p2p = zoomout(C0, ea, eb, k_end=a.k_end, step=a.step, mass_b=mb, chunk=a.chunk)
    p2p.block_until_ready()
    first_s = time.time() - t0
    t0 = time.time()
    C, p2p = zoomout(C0, ea, eb, k_end=a.k_end, step=a.step, mass_b=mb, chunk=a.chunk)
    p2p.block_until_ready()
    run_s = time.time() - t0
    peak = peak_rss_gb() * 1024.0
    n_a, n_b = ba.evecs.shape[0], bb.evecs.shape[0]
    flops = zoomout_flops(n_a, n_b, a.k_start, a.k_start, a.k_end, a.step)
    # Sanity: the refined self-consistent map is a valid index array.
    p2p = np.asarray(p2p)
    assert p2p.shape == (n_b,) and p2p.min() >= 0 and p2p.max() < n_a
    res = dict(
        benchmark="zoomout_memory",
        description="ZoomOut between two FAUST_r shapes refined 1->9 per triangle; peak RSS of the ZoomOut process",
        n_vertices=[int(n_a), int(n_b)],
        peak_rss_mb=peak,
        peak_rss_gb=peak / 1024.0,
        peak_rss_before_zoomout_mb=rss_before,
        target_gb=4.0,
        under_target=bool(peak / 1024.0 < 4.0),
        eigensolve_child_peak_rss_mb=child_rss,
        eigensolve_s=basis_s,
        eigensolve_s_per_shape=eig_s,
        zoomout_first_call_s=first_s,
        zoomout_s=run_s,
        zoomout_gflops=flops / run_s / 1e9,
        settings=dict(k_start=a.k_start, k_end=a.k_end, step=a.step, chunk=a.chunk, shapes=a.shapes),
        command=" ".join([os.path.basename(sys.executable)] + sys.argv),
        started=started,
        finished=datetime.datetime.now().isoformat(timespec="seconds"),
        wall_s=time.time() - t_all,
        **{k: v for k, v in run_info().items() if k in ("jax_version", "machine")},
    )
    print(
        f"ZoomOut {n_a} x {n_b}, {a.k_start}->{a.k_end} step {a.step}: first call {first_s:.1f}s, run {run_s:.1f}s; "
        f"peak RSS {peak:.0f} MB (before ZoomOut {rss_before:.0f} MB); eigensolve child peak {child_rss:.0f} MB"
    )
    return write_result(a.out, res)


if __name__ == "__main__":
    main()
