"""The axiomatic pipeline end to end, dfmjax against pyFM 1.3, with and without per-shape preparation.

Both sides compute, for each FAUST_r pair (a, b), the direct (orientation-preserving)
and the symmetric (orientation-reversing) point maps a -> b from WKS descriptors with
descriptor commutativity and the orientation term of Ren et al. 2018, each refined by
ZoomOut to k = 100: the pipeline of the reproduce table's baseline rows
(``dfmjax.baselines.axiomatic_maps``; ``benchmarks/pyfm_peer.pyfm_maps``), with the same
:class:`dfmjax.baselines.AxiomaticConfig` and the same number of eigenpairs
(``max(k_descr, k_refine)`` = 128, exactly, on both sides).

Three timings per pair and side, each the same work on both sides where both have it:

* ``cold``: from the two mesh files, nothing prepared: load, unit-area scaling, the
  eigensolve of both shapes, descriptors and their operators, both solves, ZoomOut.
  Ours does not read its on-disk caches (``use_cache=False``).
* ``warm_basis``: both shapes' eigenbases given (pyFM: processed ``TriMesh``es;
  ours: :class:`dfmjax.spectral.Basis`), the rest as in ``cold``. pyFM's API ties the
  descriptors and their operators to the pair (``FunctionalMapping.preprocess``/
  ``fit``), so this is the most a pyFM user can keep between pairs.
* ``warm_ops`` (ours only, no pyFM counterpart): the shapes' operators given too
  (``prepare_shape``, what ``reproduce.py`` and ``Matcher`` keep per shape).

Each side runs in a CHILD process of its own, one after the other, on the same pairs:
first a warm-up pair (imports and, for ours, the JIT compilations: ``first_pair_s``),
then ``cold`` on every timed pair (new shapes each), then ``warm_basis`` and
``warm_ops`` on the same pairs. The JSON gives medians over pairs, the ratios
pyFM / ours, the agreement of the two sides' refined maps, and their mean Euclidean
error (x100, unit area) at the ground-truth landmarks as a check that both did the work.

    python benchmarks/bench_pipeline.py                # 3 timed pairs, about 10 min here
    python benchmarks/bench_pipeline.py --pairs 1      # a quick look

Writes ``benchmarks/results/pipeline.json``.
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

from _common import run_info, write_result  # noqa: E402

KINDS = ("direct", "symmetric")


def _ours(paths, cfg, K):
    """Our side: ``(run_cold, run_warm_basis, run_warm_ops)``, each ``(a, b) -> maps``."""
    from dfmjax import baselines as bl
    from dfmjax.mesh import load_mesh, normalize_area
    from dfmjax.spectral import laplacian_basis

    bases, prepared, meshes = {}, {}, {}

    def basis(n):
        meshes[n] = normalize_area(load_mesh(paths[n], name=n))
        bases[n] = laplacian_basis(meshes[n], K, use_cache=False, exact_k=True)

    def ops(n):
        prepared[n] = bl.prepare_shape(meshes[n], bases[n], cfg, use_cache=False)

    def maps(a, b):
        return bl.axiomatic_maps(prepared[a], prepared[b], cfg, kinds=KINDS)

    def cold(a, b):
        for n in (a, b):
            basis(n)
            ops(n)
        return maps(a, b)

    def warm_basis(a, b):
        for n in (a, b):
            ops(n)
        return maps(a, b)

    return cold, warm_basis, maps


def _pyfm(paths, cfg, K):
    from pyfm_peer import _pyfm_mesh, pyfm_maps

    meshes = {}

    def run(a, b):
        return pyfm_maps(paths[a], paths[b], kinds=KINDS, cfg=cfg, k_process=K, meshes=meshes)

    def cold(a, b):
        for n in (a, b):
            meshes[paths[n]] = _pyfm_mesh(paths[n], K)
        return run(a, b)

    return cold, run, None


def _child(who: str, spec_path: str, out: str) -> None:
    """Run one side on the pairs in the spec file; write its timings and refined maps to ``out``."""
    with open(spec_path) as fh:
        spec = json.load(fh)
    from dfmjax.baselines import AxiomaticConfig

    cfg = AxiomaticConfig()
    K = max(cfg.k_descr, cfg.k_refine)
    cold, warm_basis, warm_ops = (_ours if who == "ours" else _pyfm)(spec["paths"], cfg, K)
    rec = {"pairs": []}
    t0 = time.perf_counter()
    cold(*spec["warmup"])
    rec["first_pair_s"] = time.perf_counter() - t0
    maps = {}
    stages = [("cold", cold), ("warm_basis", warm_basis)] + ([("warm_ops", warm_ops)] if warm_ops else [])
    times = {s: [] for s, _ in stages}
    for name, fn in stages:
        for a, b in spec["pairs"]:
            t0 = time.perf_counter()
            m = fn(a, b)
            times[name].append(time.perf_counter() - t0)
            if name == "cold":
                maps[f"{a}__{b}"] = np.stack([np.asarray(m[k]["zoomout"], np.int64) for k in KINDS])
    rec["times_s"] = times
    np.savez(out + ".npz", **maps)
    with open(out, "w") as fh:
        json.dump(rec, fh)


def _run_child(who, spec_path, tmp):
    out = os.path.join(tmp, f"{who}.json")
    cmd = [sys.executable, os.path.abspath(__file__), "--child", who, "--spec", spec_path, "--child_out", out]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    with open(out) as fh:
        rec = json.load(fh)
    rec["maps"] = dict(np.load(out + ".npz"))
    rec["child_wall_s"] = time.perf_counter() - t0
    return rec


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data_root", default=os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))
    p.add_argument("--pairs", type=int, default=3, help="timed pairs (each of two shapes not used before)")
    p.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "pipeline.json"))
    p.add_argument("--child", choices=("ours", "pyfm"), help=argparse.SUPPRESS)
    p.add_argument("--spec", help=argparse.SUPPRESS)
    p.add_argument("--child_out", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.child:
        return _child(a.child, a.spec, a.child_out)
    if not 1 <= a.pairs <= 9:
        p.error(f"--pairs must be in 1..9 (FAUST_r has 20 test shapes, a warm-up pair included), got {a.pairs}")
    try:
        import pyFM  # noqa: F401
    except ImportError:
        p.error("pyFM is not installed (the test extra: pip install -e '.[test]')")

    from dfmjax.datasets import ShapeDataset

    ds = ShapeDataset(os.path.join(a.data_root, "FAUST_r"))
    shapes = sorted({n for pr in ds.pairs("test") for n in pr})
    chain = [(shapes[2 * i], shapes[2 * i + 1]) for i in range(a.pairs + 1)]
    spec = {"warmup": list(chain[0]), "pairs": [list(pr) for pr in chain[1:]],
            "paths": {n: ds.mesh_path(n) for pr in chain for n in pr}}
    started = datetime.datetime.now().isoformat(timespec="seconds")
    t_all = time.time()
    with tempfile.TemporaryDirectory(prefix="bench_pipeline_") as tmp:
        spec_path = os.path.join(tmp, "spec.json")
        with open(spec_path, "w") as fh:
            json.dump(spec, fh)
        load = {}
        res = {}
        for who in ("ours", "pyfm"):
            load[who] = os.getloadavg()[0]
            print(f"{who} ...", flush=True)
            res[who] = _run_child(who, spec_path, tmp)
            print(f"  {who}: " + ", ".join(f"{s} {np.median(t):.2f} s" for s, t in res[who]["times_s"].items()), flush=True)

    def lm_error(a_, b_, p2p):
        gt = ds.ground_truth(a_, b_, "direct")
        v = ds.mesh(b_).vertices / np.sqrt(ds.area(b_))
        return float(np.linalg.norm(v[p2p[gt.src]] - v[gt.tgt], axis=1).mean() * 100)

    per_pair = []
    for i, (sa, sb) in enumerate(spec["pairs"]):
        key = f"{sa}__{sb}"
        mo, mp = res["ours"]["maps"][key], res["pyfm"]["maps"][key]
        per_pair.append(dict(
            source=sa, target=sb,
            **{f"{who}_{s}_s": res[who]["times_s"][s][i] for who in ("ours", "pyfm") for s in res[who]["times_s"]},
            agreement={k: float((mo[j] == mp[j]).mean()) for j, k in enumerate(KINDS)},
            direct_landmark_euclidean_x100=dict(ours=lm_error(sa, sb, mo[0]), pyfm=lm_error(sa, sb, mp[0])),
        ))
    med = {who: {s: float(np.median(t)) for s, t in res[who]["times_s"].items()} for who in res}
    out = dict(
        benchmark="pipeline",
        description=("direct + symmetric axiomatic maps (WKS, descriptor commutativity, orientation term, ZoomOut "
                     "to 100) per FAUST_r pair, dfmjax vs pyFM 1.3 (benchmarks/pyfm_peer.py), each side in its own "
                     "process; cold = from the mesh files (eigensolves included, no cache), warm_basis = eigenbases "
                     "given, warm_ops = our per-shape operators given too (no pyFM counterpart)"),
        settings=dict(pairs=spec["pairs"], warmup=spec["warmup"], eigenpairs=128, kinds=list(KINDS)),
        median_s=med,
        speedup_vs_pyfm=dict(cold=med["pyfm"]["cold"] / med["ours"]["cold"],
                             warm_basis=med["pyfm"]["warm_basis"] / med["ours"]["warm_basis"]),
        ours_warm_ops_vs_pyfm_warm_basis=med["pyfm"]["warm_basis"] / med["ours"]["warm_ops"],
        first_pair_s={who: res[who]["first_pair_s"] for who in res},
        child_wall_s={who: res[who]["child_wall_s"] for who in res},
        per_pair=per_pair,
        load_average_1m_at_start=load,
        note=("single runs on a shared 2-core machine, the two sides one after the other; first_pair_s (the warm-up "
              "pair, cold) includes imports and, for ours, every JIT compilation; the timed pairs exclude them"),
        command=" ".join([os.path.basename(sys.executable)] + sys.argv),
        started=started, wall_s=time.time() - t_all,
        **{k: v for k, v in run_info().items() if k in ("jax_version", "machine")},
    )
    print(json.dumps({k: out[k] for k in ("median_s", "speedup_vs_pyfm", "ours_warm_ops_vs_pyfm_warm_basis")}, indent=1))
    write_result(a.out, out)
    return out


if __name__ == "__main__":
    main()
