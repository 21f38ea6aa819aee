"""Subprocess worker of tests/test_distributed.py.

JAX fixes its device count when it starts, so every scenario that needs several
(simulated) devices or several processes runs here, in a fresh interpreter:

  python tests/_dist_worker.py sim --family DIR --out DIR [--steps N]
      (in the environment of dfmjax.distributed.simulated_cpu_env(2): 2 simulated CPU
      devices, NPROC raised so their collectives cannot starve): trains the same
      run twice, single-device and data-parallel over both devices (stopped after step 1
      and resumed), and evaluates the
      single-device parameters unsharded and over both devices. Writes
      params_single.npz, params_dp.npz, losses.json, eval_single.pkl, eval_dp.pkl,
      maps_single/ under --out.

  python tests/_dist_worker.py mp --family DIR --out DIR --port P --process_id I [--num_processes 2]
      one of two real processes (jax.distributed on 127.0.0.1:P, one CPU device each,
      gloo collectives): trains data-parallel over the 2-process mesh, then evaluates the
      sim run's single-device checkpoint with the pairs split over the processes.
      Process 0 writes params_mp.npz, eval_mp.pkl and maps_mp/ under --out.

Everything is tiny (714-vertex template family, DiffusionNet width 16) so each
scenario compiles a handful of functions and runs in well under a minute.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def tiny_config(family: str, steps: int, batch_pairs: int = 4):
    from dfmjax.model import ModelConfig
    from dfmjax.train import TrainConfig

    model = ModelConfig(
        backbone="diffusionnet",
        backbone_cfg=(("preset", "cpu"), ("width", 16), ("n_blocks", 1), ("out_dim", 16), ("k_eig", 32)),
        k=10,
    )
    return TrainConfig(model=model, data_root=family, batch_pairs=batch_pairs, steps=steps, lr=1e-3, lr_end=1e-4,
                       seed=3, augment=True, n_val_pairs=0)


def flat_params(params) -> dict:
    import jax
    import numpy as np

    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    return {jax.tree_util.keystr(k): np.asarray(v) for k, v in leaves}


def eval_pairs(ds):
    test = ds.split("test")
    train = ds.split("train")
    return [(test[0], test[1]), (test[1], test[0]), (train[0], test[0]), (train[1], train[0])]


def make_matcher(cfg, params):
    from dfmjax.inference import Matcher

    return Matcher(cfg.model, params, k_refine=14, zoomout_step=2, quantum=256)


def run_eval(matcher, ds, save_maps=None, **kw):
    from dfmjax.evaluation import evaluate

    res = evaluate(matcher, ds, eval_pairs(ds), geodesics="dijkstra", refine=True, save_maps=save_maps,
                   progress=False, **kw)
    res.pop("wall_time_s")
    return res


def _quiet():
    from absl import logging

    logging.set_verbosity(logging.ERROR)


_T0 = time.time()


def _tick(what: str) -> None:
    print(f"[{time.time() - _T0:6.1f} s] {what}", file=sys.stderr, flush=True)


def cmd_sim(a):
    import jax
    import numpy as np

    from dfmjax.batching import build_bank
    from dfmjax.datasets import ShapeDataset
    from dfmjax.train import train

    _quiet()
    assert jax.device_count() >= 2, f"needs XLA_FLAGS=--xla_force_host_platform_device_count=2, has {jax.devices()}"
    cfg = tiny_config(a.family, a.steps)
    ds = ShapeDataset(a.family)
    bank = build_bank(ds, ds.split("train"), cfg.model, progress=False)
    _tick("bank")
    logs = {}
    out = {}
    for mode, dp in (("single", False), ("dp", True)):
        lines = []
        kw = dict(ckpt_every=a.steps, log_every=1, watchdog_s=0, progress=False, bank=bank, data_parallel=dp,
                  log=lines.append)
        if dp:  # killed after step 1, resumed: exercises restore_replicated too
            train(cfg, os.path.join(a.out, f"run_{mode}"), stop_at=1, **kw)
        params, hist = train(cfg, os.path.join(a.out, f"run_{mode}"), **kw)
        np.savez(os.path.join(a.out, f"params_{mode}.npz"), **flat_params(params))
        logs[mode] = lines
        out[mode] = params
        _tick(f"train {mode}")
    with open(os.path.join(a.out, "losses.json"), "w") as f:
        json.dump({m: [json.loads(l) for l in open(os.path.join(a.out, f"run_{m}", "history.jsonl"))] for m in logs}
                  | {"logs": logs}, f)
    matcher = make_matcher(cfg, out["single"])
    with open(os.path.join(a.out, "eval_single.pkl"), "wb") as f:
        pickle.dump(run_eval(matcher, ds, save_maps=os.path.join(a.out, "maps_single")), f)
    _tick("eval single")
    with open(os.path.join(a.out, "eval_dp.pkl"), "wb") as f:
        pickle.dump(run_eval(matcher, ds, devices=jax.local_devices()), f)
    _tick("eval devices")


def cmd_mp(a):
    from dfmjax import distributed as dist

    dist.initialize(f"127.0.0.1:{a.port}", a.num_processes, a.process_id)
    import jax
    import numpy as np

    from dfmjax.batching import build_bank
    from dfmjax.datasets import ShapeDataset
    from dfmjax.inference import Matcher
    from dfmjax.train import train

    _quiet()
    assert jax.process_count() == a.num_processes and jax.device_count() == a.num_processes, jax.devices()
    cfg = tiny_config(a.family, a.steps)
    ds = ShapeDataset(a.family)
    bank = build_bank(ds, ds.split("train"), cfg.model, progress=False)
    params, _ = train(cfg, os.path.join(a.out, "run_mp"), ckpt_every=a.steps, log_every=1, watchdog_s=120,
                      progress=False, bank=bank)  # data_parallel: on by default (2 devices)
    if jax.process_index() == 0:
        np.savez(os.path.join(a.out, "params_mp.npz"), **flat_params(params))
    # the single-device run's checkpoint (saved on device 0) loads in every process
    single = Matcher.from_checkpoint(os.path.join(a.out, "run_single"))
    matcher = make_matcher(cfg, single.params)
    res = run_eval(matcher, ds, save_maps=os.path.join(a.out, "maps_mp"), shard_processes=True)
    if jax.process_index() == 0:
        with open(os.path.join(a.out, "eval_mp.pkl"), "wb") as f:
            pickle.dump(res, f)
    print(f"process {jax.process_index()}: done", flush=True)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["sim", "mp"])
    p.add_argument("--family", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--port", type=int, default=0)
    p.add_argument("--process_id", type=int, default=0)
    p.add_argument("--num_processes", type=int, default=2)
    a = p.parse_args()
    {"sim": cmd_sim, "mp": cmd_mp}[a.mode](a)


if __name__ == "__main__":
    main()
