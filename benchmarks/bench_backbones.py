"""Forward and forward+backward time per FAUST_r shape of the backbones (CPU).

Times ``Backbone.apply`` (forward) and ``value_and_grad`` of a scalar loss of
its output with respect to the parameters (forward+backward), both
jit-compiled, on one FAUST_r shape (~5k vertices), for the DiffusionNet CPU
configuration and, when ``dfmjax/features/kpconv.py`` is importable, the
KPConv CPU configuration in the same run (ratio DiffusionNet / KPConv).
Reports the minimum and the median over repeats (the machine is shared, so
the minimum is the better estimate of the cost; the median shows contention).

    python benchmarks/bench_backbones.py [--shape tr_reg_080] [--repeats 15]
        [--data ../shared/data] [--sweep]

Writes ``benchmarks/results/backbones.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
import time
import traceback

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from dfmjax.mesh import load_mesh  # noqa: E402
from dfmjax.spectral import laplacian_basis  # noqa: E402


def _timeit(f, repeats):
    jax.block_until_ready(f())  # compile + warm
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(f())
        ts.append(time.perf_counter() - t)
    return 1e3 * float(np.min(ts)), 1e3 * float(np.median(ts))


def bench_backbone(module, cfg, mesh, basis, repeats):
    """Time one backbone configuration on one mesh; returns a dict of figures."""
    t0 = time.perf_counter()
    inp = module.preprocess(mesh, basis, cfg)
    t_pre = time.perf_counter() - t0
    s = module.sizes(inp)
    x = {k: jnp.asarray(v) for k, v in module.pad(inp, s).items()}
    net = module.Backbone(cfg)
    params = net.init(jax.random.PRNGKey(0), x)
    n_params = int(sum(a.size for a in jax.tree_util.tree_leaves(params)))
    fwd = jax.jit(net.apply)
    vg = jax.jit(jax.value_and_grad(lambda p, x: jnp.mean(net.apply(p, x) ** 2)))
    t0 = time.perf_counter()
    jax.block_until_ready(fwd(params, x))
    t_c1 = time.perf_counter() - t0
    t0 = time.perf_counter()
    jax.block_until_ready(vg(params, x))
    t_c2 = time.perf_counter() - t0
    f_min, f_med = _timeit(lambda: fwd(params, x), repeats)
    b_min, b_med = _timeit(lambda: vg(params, x), repeats)
    cfgd = dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else repr(cfg)
    return {
        "config": cfgd,
        "sizes": s,
        "n_params": n_params,
        "preprocess_s": t_pre,
        "compile_fwd_s": t_c1,
        "compile_fwd_bwd_s": t_c2,
        "fwd_ms_min": f_min,
        "fwd_ms_median": f_med,
        "fwd_bwd_ms_min": b_min,
        "fwd_bwd_ms_median": b_med,
    }


def _line(name, r):
    return (
        f"{name:28s} params {r['n_params']:8d}  fwd {r['fwd_ms_min']:7.1f} ms (median {r['fwd_ms_median']:7.1f})"
        f"  fwd+bwd {r['fwd_bwd_ms_min']:7.1f} ms (median {r['fwd_bwd_ms_median']:7.1f})"
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))
    ap.add_argument("--shape", default="tr_reg_080")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--sweep", action="store_true", help="also time a few DiffusionNet sizes")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "backbones.json"))
    a = ap.parse_args(argv)

    from dfmjax.features import diffusionnet as dn

    mesh = load_mesh(os.path.join(a.data, "FAUST_r", "vtx_5k", a.shape + ".off"))
    basis = laplacian_basis(mesh, 30)
    res = {
        "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
        "timestamp": datetime.datetime.now().isoformat(timespec="seconds"),
        "shape": a.shape,
        "n_vertices": mesh.n_vertices,
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "load_avg_start": os.getloadavg(),
        "diffusionnet": {},
        "kpconv": {},
    }
    dn_cfgs = {"CPU_CONFIG": dn.CPU_CONFIG, "CPU_LARGE_CONFIG": dn.CPU_LARGE_CONFIG}
    if a.sweep:
        dn_cfgs.update(
            {
                "FULL_CONFIG": dn.FULL_CONFIG,
                "w32_b4_k128_mlp1": dataclasses.replace(dn.CPU_CONFIG, width=32, n_blocks=4, k_eig=128, mlp_depth=1),
                "w48_b3_k64_mlp1": dataclasses.replace(dn.CPU_CONFIG, width=48, n_blocks=3, k_eig=64, mlp_depth=1),
                "CPU_sparse_gradient": dataclasses.replace(dn.CPU_CONFIG, gradient_mode="sparse"),
            }
        )
    for name, cfg in dn_cfgs.items():
        r = bench_backbone(dn, cfg, mesh, basis, a.repeats)
        res["diffusionnet"][name] = r
        print(_line("diffusionnet " + name, r), flush=True)

    try:
        from dfmjax.features import kpconv  # noqa: F401

        names = [n for n in ("CPU", "CPU_CONFIG") if hasattr(kpconv, n)]
        if not names:
            raise RuntimeError("dfmjax.features.kpconv defines no CPU / CPU_CONFIG configuration")
        kp_cfgs = {n: getattr(kpconv, n) for n in names}
        for name, cfg in kp_cfgs.items():
            r = bench_backbone(kpconv, cfg, mesh, basis, a.repeats)
            res["kpconv"][name] = r
            print(_line("kpconv " + name, r), flush=True)
        d = res["diffusionnet"]["CPU_CONFIG"]
        k = next(iter(res["kpconv"].values()))
        res["ratio_diffusionnet_over_kpconv"] = {
            "fwd": d["fwd_ms_min"] / k["fwd_ms_min"],
            "fwd_bwd": d["fwd_bwd_ms_min"] / k["fwd_bwd_ms_min"],
        }
        print("ratio DiffusionNet/KPConv (min times):", res["ratio_diffusionnet_over_kpconv"])
    except Exception as e:  # KPConv is written by another engineer; absent or broken is reported, not fatal
        res["kpconv"] = {"unavailable": f"{type(e).__name__}: {e}"}
        res["kpconv_traceback"] = traceback.format_exc(limit=3)
        print("KPConv not benchmarked:", res["kpconv"]["unavailable"])
    res["load_avg_end"] = os.getloadavg()
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    from dfmjax.cache import atomic_write_text

    atomic_write_text(a.out, json.dumps(res, indent=2, default=str))
    print("wrote", a.out)


if __name__ == "__main__":
    main()
