"""KPConv backbone timings at FAUST_r size -> benchmarks/results/kpconv.json.

For the CPU and PAPER configurations: parameter count, forward and
forward+backward time per shape (one shape at a time, jit-compiled), and one
*training step* of the dual Siamese feature extractor: 4 pairs = 8 shapes
through 2 networks with separate parameters (vmap over the shapes), forward and
backward of a stand-in loss (the functional-map layer and loss are not
included: they are small next to the networks). Also the neighbour limits
re-calibrated on the FAUST_r training shapes (against the ones baked into the
configs), and a peer for the convolution itself: one level-0 KPConv layer in
vectorised numpy against the jit-compiled JAX one, at FAUST_r size (ratio).

Usage:
  python benchmarks/bench_kpconv.py [--configs CPU,PAPER] [--repeats 3]
      [--no_paper_step] [--override CPU:first_features=48,out_dim=96]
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

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from dfmjax.features import kpconv as K  # noqa: E402
from dfmjax.mesh import load_mesh  # noqa: E402


def _timeit(fn, repeats):
    jax.block_until_ready(fn())  # warm (compiled already)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), float(np.min(ts))


def _batch(cfg, meshes):
    raw = [K.preprocess(m, None, cfg) for m in meshes]
    S = {}
    for r in raw:
        for k, v in K.sizes(r).items():
            S[k] = max(S.get(k, 0), v)
    padded = [K.pad(r, S) for r in raw]
    return {k: jnp.stack([jnp.asarray(d[k]) for d in padded]) for k in padded[0]}, S


def bench_config(name, cfg, meshes, repeats, do_step):
    res = {"config": {f: getattr(cfg, f) for f in cfg.__dataclass_fields__}}
    batch, S = _batch(cfg, meshes)
    res["padded_sizes"] = S
    one = {k: v[0] for k, v in batch.items()}
    model = K.Backbone(cfg)
    t = time.perf_counter()
    params = jax.jit(model.init)(jax.random.PRNGKey(0), one)
    jax.block_until_ready(params)
    res["init_compile_s"] = time.perf_counter() - t
    res["params"] = K.count_params(params)
    print(f"[{name}] parameters: {res['params']:,}  padded sizes: {S}", flush=True)

    fwd = jax.jit(model.apply)

    def loss1(p, x):
        return jnp.mean(jnp.square(model.apply(p, x)))

    fb = jax.jit(jax.value_and_grad(loss1))
    t = time.perf_counter()
    jax.block_until_ready(fwd(params, one))
    res["forward_compile_s"] = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(fb(params, one))
    res["forward_backward_compile_s"] = time.perf_counter() - t
    res["forward_s_per_shape"], res["forward_s_per_shape_min"] = _timeit(lambda: fwd(params, one), repeats)
    res["forward_backward_s_per_shape"], res["forward_backward_s_per_shape_min"] = _timeit(
        lambda: fb(params, one), repeats
    )
    print(
        f"[{name}] per shape: forward {res['forward_s_per_shape'] * 1e3:.1f} ms, "
        f"forward+backward {res['forward_backward_s_per_shape'] * 1e3:.1f} ms",
        flush=True,
    )
    if do_step:
        # dual Siamese step: 2 networks (separate parameters) x 8 shapes, vmapped
        params2 = jax.jit(model.init)(jax.random.PRNGKey(1), one)
        key = jax.random.PRNGKey(2)

        def step_loss(ps, b, key):
            keys = jax.random.split(key, b["xyz"].shape[0])
            b = jax.vmap(lambda x, k: K.augment(x, k, cfg))(b, keys)
            tot = 0.0
            for p in ps:
                out = jax.vmap(lambda x: model.apply(p, x))(b)
                tot = tot + jnp.mean(jnp.square(out))
            return tot

        step = jax.jit(jax.value_and_grad(step_loss))
        ps = (params, params2)
        t = time.perf_counter()
        jax.block_until_ready(step(ps, batch, key))
        res["train_step_compile_s"] = time.perf_counter() - t
        res["train_step_s"], res["train_step_s_min"] = _timeit(lambda: step(ps, batch, key), max(1, repeats))
        res["train_step_shapes"] = int(batch["xyz"].shape[0])
        print(
            f"[{name}] training step (4 pairs = {res['train_step_shapes']} shapes x 2 networks, fwd+bwd): "
            f"{res['train_step_s']:.2f} s (compile {res['train_step_compile_s']:.1f} s)",
            flush=True,
        )
    return res


def numpy_kpconv(query, support, nbr, feats, kernel, kp, extent):
    """Vectorised numpy KPConv (the peer): same maths as dfmjax.features.kpconv.kpconv."""
    S = len(support)
    sup = np.concatenate([support, np.full((1, 3), 1e6, support.dtype)])
    fe = np.concatenate([feats, np.zeros((1, feats.shape[1]), feats.dtype)])
    rel = sup[nbr] - query[:, None]
    d = np.linalg.norm(rel[:, :, None, :] - kp[None, None], axis=-1)
    w = np.maximum(1 - d / extent, 0) * (nbr < S)[:, :, None]
    wf = np.einsum("qhk,qhc->qkc", w, fe[nbr], optimize=True)
    return wf.reshape(len(query), -1) @ kernel.reshape(-1, kernel.shape[2])


def bench_layer(cfg, mesh, repeats, channels=32):
    inp = K.preprocess(mesh, None, cfg)
    xyz, nbr = inp["xyz"], inp["neighbors_0"]
    rng = np.random.default_rng(0)
    feats = rng.standard_normal((len(xyz), channels)).astype(np.float32)
    kernel = rng.standard_normal((cfg.num_kernel_points, channels, channels)).astype(np.float32)
    kp = K.kernel_points_for_level(cfg, 0)
    ext = cfg.kp_extent * cfg.level_dl(0)
    f = jax.jit(K.kpconv, static_argnums=6)
    args = [jnp.asarray(a) for a in (xyz, xyz, nbr, feats, kernel, kp)]
    jt, _ = _timeit(lambda: f(*args, ext), repeats)
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        ref = numpy_kpconv(xyz, xyz, nbr, feats, kernel, kp, ext)
        t.append(time.perf_counter() - t0)
    nt = float(np.median(t))
    err = float(np.abs(np.asarray(f(*args, ext)) - ref).max() / np.abs(ref).max())
    out = dict(points=len(xyz), neighbors=int(nbr.shape[1]), channels=channels, kernel_points=cfg.num_kernel_points,
               jax_s=jt, numpy_s=nt, numpy_over_jax=nt / jt, max_rel_diff=err)
    print(f"[layer] level-0 KPConv {len(xyz)} pts x {nbr.shape[1]} nbrs, {channels}->{channels}: "
          f"jax {jt * 1e3:.2f} ms, numpy {nt * 1e3:.2f} ms (numpy/jax {nt / jt:.1f}x)", flush=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.environ.get("DFMJAX_DATA", os.path.join(REPO, "..", "shared", "data")))
    ap.add_argument("--configs", default="CPU,PAPER")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no_paper_step", action="store_true", help="skip the (slow) PAPER training step")
    ap.add_argument("--override", action="append", default=[],
                    help="NAME:field=value,... to try a variant of a named config")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "kpconv.json"))
    args = ap.parse_args()

    mesh_dir = os.path.join(args.data, "FAUST_r", "vtx_5k")
    train = [load_mesh(os.path.join(mesh_dir, f"tr_reg_{i:03d}.off")) for i in range(80)]
    meshes = train[:8]  # 4 pairs

    result = {
        "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
        "timestamp": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__,
                    "device": str(jax.devices()[0]), "loadavg_start": os.getloadavg()},
        "data": "FAUST_r vtx_5k, tr_reg_000..007 (timings), tr_reg_000..079 (calibration)",
    }

    t = time.perf_counter()
    cal = K.calibrate(train, K.PAPER)
    result["calibration"] = {
        "keep_ratio": 0.8,
        "seconds": time.perf_counter() - t,
        "neighbor_limits": list(cal.neighbor_limits),
        "pool_limits": list(cal.pool_limits),
        "baked_in_neighbor_limits": list(K.PAPER.neighbor_limits),
        "baked_in_pool_limits": list(K.PAPER.pool_limits),
    }
    print(f"[calibration] FAUST_r train (80 shapes): neighbours {cal.neighbor_limits}, pools {cal.pool_limits} "
          f"(configs: {K.PAPER.neighbor_limits}, {K.PAPER.pool_limits})", flush=True)
    pts = [len(K.preprocess(m, None, K.PAPER)["xyz"]) for m in train[:20]]
    result["level0_points"] = {"mean": float(np.mean(pts)), "min": int(np.min(pts)), "max": int(np.max(pts))}

    overrides = {}
    for o in args.override:
        name, spec = o.split(":", 1)
        kv = {}
        for item in spec.split(","):
            k, v = item.split("=")
            kv[k] = type(getattr(K.PAPER, k))(v) if not isinstance(getattr(K.PAPER, k), bool) else v == "True"
        overrides[name] = kv

    result["configs"] = {}
    for name in args.configs.split(","):
        cfg = getattr(K, name)
        label = name
        if name in overrides:
            kv = dict(overrides[name])
            if "num_levels" in kv:
                L = kv["num_levels"]
                kv.setdefault("neighbor_limits", K.PAPER.neighbor_limits[:L])
                kv.setdefault("pool_limits", K.PAPER.pool_limits[: L - 1])
            cfg = cfg.replace(**kv)
            label = name + "+" + ",".join(f"{k}={v}" for k, v in overrides[name].items())
        do_step = not (name == "PAPER" and args.no_paper_step)
        result["configs"][label] = bench_config(label, cfg, meshes, args.repeats, do_step)

    result["layer_peer"] = bench_layer(K.PAPER, train[0], args.repeats)
    c = result["configs"]
    if "CPU" in c and "PAPER" in c:
        result["paper_over_cpu"] = {
            "params": c["PAPER"]["params"] / c["CPU"]["params"],
            "forward": c["PAPER"]["forward_s_per_shape"] / c["CPU"]["forward_s_per_shape"],
            "forward_backward": c["PAPER"]["forward_backward_s_per_shape"] / c["CPU"]["forward_backward_s_per_shape"],
        }
        if "train_step_s" in c["PAPER"]:
            result["paper_over_cpu"]["train_step"] = c["PAPER"]["train_step_s"] / c["CPU"]["train_step_s"]
        print(f"[ratio] PAPER / CPU: {result['paper_over_cpu']}", flush=True)
    result["machine"]["loadavg_end"] = os.getloadavg()

    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1, default=lambda o: list(o) if isinstance(o, tuple) else str(o))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
