"""Eigenbasis time: dfmjax.spectral.laplacian_basis against pyFM's TriMesh.process, same shapes, one run.

    python benchmarks/bench_bases.py --n_shapes 4 --ks 30,100,200

Both solve the same generalised problem (cotangent stiffness, lumped mass,
shift-invert Lanczos); no cache is used. Reports seconds per shape, the ratio
(pyFM / ours) and the largest relative eigenvalue difference. Writes
``benchmarks/results/bases.json``.
"""

import argparse
import os
import sys
import time

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from _common import run_info, write_result  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))
    ap.add_argument("--n_shapes", type=int, default=4)
    ap.add_argument("--ks", default="30,100,200")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "bases.json"))
    a = ap.parse_args()
    import pyFM.mesh

    from dfmjax.mesh import load_mesh
    from dfmjax.spectral import laplacian_basis

    paths = [os.path.join(a.data, "FAUST_r", "vtx_5k", f"tr_reg_{80 + i:03d}.off") for i in range(a.n_shapes)]
    rows = []
    for k in [int(x) for x in a.ks.split(",")]:
        t_ours, t_pyfm, rel = [], [], []
        for p in paths:
            m = load_mesh(p)
            t = time.perf_counter()
            b = laplacian_basis(m, k, use_cache=False, exact_k=True)
            t_ours.append(time.perf_counter() - t)
            pm = pyFM.mesh.TriMesh(m.vertices, m.faces)
            t = time.perf_counter()
            pm.process(k=k, intrinsic=False, verbose=False)
            t_pyfm.append(time.perf_counter() - t)
            rel.append(float(np.max(np.abs(b.evals[1:] - pm.eigenvalues[1:]) / pm.eigenvalues[1:])))
        row = dict(k=k, ours_s=float(np.median(t_ours)), pyfm_s=float(np.median(t_pyfm)),
                   ratio_pyfm_over_ours=float(np.median(np.array(t_pyfm) / np.array(t_ours))),
                   max_rel_eigenvalue_diff=max(rel))
        print(f"k={k:4d}: ours {row['ours_s']:.2f} s  pyFM {row['pyfm_s']:.2f} s  ratio {row['ratio_pyfm_over_ours']:.2f}  "
              f"max rel eigenvalue diff {row['max_rel_eigenvalue_diff']:.1e}")
        rows.append(row)
    res = dict(shapes=[os.path.basename(p) for p in paths], results=rows,
               note="per-shape median seconds; ours computes exactly k eigenpairs here (exact_k=True) with one BLAS "
                    "thread; pyFM uses its defaults", **run_info())
    write_result(a.out, res)


if __name__ == "__main__":
    main()
