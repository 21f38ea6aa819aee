"""Scaling out: pre-processing over a process pool, training over (simulated) devices.

1. Pre-processing throughput (shapes/min): every shape's eigenbasis and backbone
   inputs (what :func:`dfmjax.batching.build_bank` needs, i.e.
   :func:`dfmjax.batching.preprocess_shape`) over
   :func:`dfmjax.parallel.map_with_progress` with 1 and 2 worker processes, each
   time into a FRESH temporary cache directory (nothing reused), on a generated
   family (:func:`dfmjax.synthetic.write_family`, ``n_subdiv=2``: ~2.7k vertices a
   shape) or, with ``--faust N``, the first N FAUST_r shapes. Pool start-up (spawn,
   imports) is included in the time.
2. Training steps/s on 1, 2 and 4 simulated CPU devices: a child process per
   device count (``XLA_FLAGS=--xla_force_host_platform_device_count=n``, the same
   ``NPROC`` thread-pool size for all) runs the tiny test run of
   tests/_dist_worker.py (DiffusionNet width 16, 4 pairs/step, global batch fixed):
   the plain jit step on 1 device, :func:`dfmjax.distributed.make_sharded_train_step`
   on 2 and 4.

    python benchmarks/bench_scaling.py [--shapes 8] [--steps 10] [--faust 0]

Writes ``benchmarks/results/scaling.json``. Read the ``note`` in it: simulated CPU
devices share the same cores, so these figures say nothing about speed-up on real
accelerators.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "tests"))

NOTE = (
    "Simulated CPU devices (--xla_force_host_platform_device_count) are partitions of ONE CPU: all of them "
    "share the same cores and XLA's one CPU thread pool, and their collectives are in-memory copies. Sharding "
    "a fixed global batch of 4 pairs over them therefore cannot speed a step up; the steps/s figures measure "
    "the overhead of SPMD partitioning and in-process collectives (and show that the sharded step compiles, "
    "runs and agrees with the single-device one, which the tests check). They say nothing about real "
    "accelerators, where each device has its own compute and memory: there a step on N devices does 1/N of "
    "the per-pair work plus one all-reduce of the gradients (the parameter count in floats, small here), so "
    "it scales while each device still gets enough pairs to stay busy; with the paper's 4 pairs per step "
    "that is at most 4 devices, beyond which the global batch (and so the optimisation) has to change. "
    "The pre-processing figures are real processes on real cores, but on a shared 2-core machine the "
    "2-worker speed-up is bounded by whatever else runs (see load_avg)."
)


def _prep_job(args):
    """One shape's basis and backbone inputs into the cache (module level: picklable)."""
    root, name, model_json, kb, cache = args
    from dfmjax import cache as dcache
    from dfmjax.batching import preprocess_shape
    from dfmjax.datasets import ShapeDataset
    from dfmjax.model import ModelConfig

    dcache.set_cache_dir(cache)
    preprocess_shape(ShapeDataset(root), name, ModelConfig.from_json(model_json), kb)
    return name


def bench_preprocessing(root, names, workers_list, model):
    from dfmjax.batching import basis_size
    from dfmjax.parallel import map_with_progress

    out = {}
    for w in workers_list:
        with tempfile.TemporaryDirectory(prefix="dfmjax-bench-cache-") as cache:
            jobs = [(root, n, model.to_json(), basis_size(model), cache) for n in names]
            t0 = time.perf_counter()
            map_with_progress(_prep_job, jobs, desc=f"pre-processing, {w} worker(s)", workers=w, progress=False)
            dt = time.perf_counter() - t0
        out[str(w)] = {"workers": w, "shapes": len(names), "seconds": dt, "shapes_per_min": 60 * len(names) / dt}
        print(f"pre-processing: {w} worker(s): {len(names)} shapes in {dt:.1f} s = {60 * len(names) / dt:.1f} shapes/min",
              flush=True)
    return out


def child_steps(family: str, steps: int, out: str) -> None:
    """(child process) steps/s of the tiny run on all (simulated) devices."""
    import jax
    import numpy as np
    from absl import logging

    from _dist_worker import tiny_config
    from dfmjax import distributed as dist
    from dfmjax.batching import build_bank
    from dfmjax.datasets import ShapeDataset
    from dfmjax.train import batch_for_step, init_params, make_optimizer, make_train_step, train_step_fn

    logging.set_verbosity(logging.ERROR)
    cfg = tiny_config(family, steps)
    ds = ShapeDataset(family)
    bank = build_bank(ds, ds.split("train"), cfg.model, progress=False)
    opt = make_optimizer(cfg)
    params = init_params(jax.random.PRNGKey(cfg.seed), cfg.model, {k: v[0] for k, v in bank.records.items()})
    opt_state = opt.init(params)
    mesh = dist.resolve_data_parallel(None, cfg.batch_pairs)
    if mesh is None:
        step_fn = make_train_step(cfg, opt)
        batches = [jax.device_put(batch_for_step(bank, cfg, s)) for s in range(steps + 1)]
    else:
        # the host-batch step: (params, opt_state, rec_m, rec_n, lm, key), the batch arguments sharded
        step_fn = dist.make_sharded_train_step(train_step_fn(cfg, opt, pair_map="vmap"), mesh, n_args=6,
                                               batch_args=(2, 3, 4), n_out=3)
        params, opt_state = dist.replicate((params, opt_state), mesh)
        batches = [dist.shard_batch(batch_for_step(bank, cfg, s), mesh, cfg.batch_pairs) for s in range(steps + 1)]
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    params, opt_state, loss = step_fn(params, opt_state, *batches[0], key)
    jax.block_until_ready(loss)
    t1 = time.perf_counter()
    for s in range(1, steps + 1):
        params, opt_state, loss = step_fn(params, opt_state, *batches[s], jax.random.fold_in(key, s))
    jax.block_until_ready((params, loss))
    t2 = time.perf_counter()
    with open(out, "w") as f:
        json.dump({"devices": jax.device_count(), "mesh_devices": 1 if mesh is None else mesh.size,
                   "step": "plain jit" if mesh is None else "sharded (NamedSharding over 'data')",
                   "batch_pairs": cfg.batch_pairs, "pairs_per_device": cfg.batch_pairs // (1 if mesh is None else mesh.size),
                   "steps": steps, "compile_and_first_step_s": t1 - t0, "steps_per_s": steps / (t2 - t1),
                   "final_loss": float(np.asarray(loss))}, f)


def bench_training(family, steps, devices_list, nproc):
    from dfmjax.distributed import simulated_cpu_env

    out = {}
    for n in devices_list:
        with tempfile.NamedTemporaryFile(suffix=".json") as tmp:
            env = simulated_cpu_env(n)
            env["NPROC"] = str(nproc)
            env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
            cmd = [sys.executable, os.path.abspath(__file__), "--child_steps", tmp.name, "--family", family,
                   "--steps", str(steps)]
            p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
            if p.returncode != 0:
                raise RuntimeError(f"{n} devices: child failed\n{p.stderr[-3000:]}")
            with open(tmp.name) as f:
                r = json.load(f)
        out[str(n)] = r
        print(f"training: {n} simulated device(s): {r['steps_per_s']:.2f} steps/s "
              f"(compile + first step {r['compile_and_first_step_s']:.1f} s)", flush=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--shapes", type=int, default=8, help="generated shapes to pre-process")
    ap.add_argument("--faust", type=int, default=0, help="pre-process the first N FAUST_r shapes instead")
    ap.add_argument("--steps", type=int, default=10, help="timed training steps (after the compiling one)")
    ap.add_argument("--nproc", type=int, default=16, help="NPROC (XLA CPU thread pool) of every training child")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "scaling.json"))
    ap.add_argument("--family", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--child_steps", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child_steps:
        return child_steps(a.family, a.steps, a.child_steps)

    from _dist_worker import tiny_config
    from dfmjax.datasets import ShapeDataset
    from dfmjax.synthetic import write_family

    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="dfmjax-bench-scaling-") as tmp:
        os.environ["DFMJAX_CACHE"] = os.path.join(tmp, "cache")  # the children's training cache
        if a.faust:
            root = os.path.abspath(os.path.join(REPO, "..", "shared", "data", "FAUST_r"))
            names = ShapeDataset(root).names[: a.faust]
            prep_data = f"FAUST_r (first {len(names)} shapes, ~5k vertices)"
        else:
            root = write_family(os.path.join(tmp, "prep_family"), n_train=a.shapes, n_test=0, seed=1, n_subdiv=2)
            names = ShapeDataset(root).names
            prep_data = f"generated family, n_subdiv=2 ({len(names)} shapes)"
        n_vert = [ShapeDataset(root).mesh(n).n_vertices for n in names]
        model = tiny_config(root, 1).model
        train_backbone = dict(model.backbone_cfg)
        # the same DiffusionNet inputs as the paper-sized CPU run would need: k_eig 64 bases
        model = model.__class__(backbone="diffusionnet", backbone_cfg=(("preset", "cpu"),), k=30)
        prep = bench_preprocessing(root, names, [1, 2], model)
        fam = write_family(os.path.join(tmp, "train_family"), n_train=4, n_test=2, seed=0, n_subdiv=1)
        trn = bench_training(fam, a.steps, [1, 2, 4], a.nproc)
    res = {
        "command": " ".join([os.path.basename(sys.executable)] + sys.argv),
        "timestamp": datetime.datetime.now().isoformat(timespec="seconds"),
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
        "load_avg_start": load0,
        "load_avg_end": os.getloadavg(),
        "preprocessing": {
            "data": prep_data,
            "n_vertices": {"min": min(n_vert), "max": max(n_vert)},
            "what": "laplacian_basis (k=64) + DiffusionNet preprocess (operators) per shape, fresh cache, "
                    "dfmjax.parallel.map_with_progress (spawned process pool; start-up included)",
            "results": prep,
            "ratio_2_over_1_workers": prep["2"]["shapes_per_min"] / prep["1"]["shapes_per_min"],
        },
        "training": {
            "model": "DiffusionNet " + ", ".join(f"{k}={v}" for k, v in sorted(train_backbone.items())) + ", k=10",
            "data": "generated family, n_subdiv=1 (714-vertex template), 4 training shapes",
            "nproc": a.nproc,
            "results": trn,
            "ratio_vs_1_device": {n: trn[n]["steps_per_s"] / trn["1"]["steps_per_s"] for n in trn},
        },
        "note": NOTE,
    }
    os.makedirs(os.path.dirname(a.out), exist_ok=True)
    with open(a.out, "w") as f:
        json.dump(res, f, indent=1)
    print(f"pre-processing 2 / 1 workers: {res['preprocessing']['ratio_2_over_1_workers']:.2f}x; "
          "training vs 1 device: " + ", ".join(f"{n}: {r:.2f}x" for n, r in res["training"]["ratio_vs_1_device"].items()))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
