"""Test-time adaptation cost: 200 unsupervised steps on one 5k-vertex FAUST_r pair.

    python benchmarks/bench_adapt.py --checkpoint dfmjax/pretrained/faust_wks --steps 200

Times, on one pair (tr_reg_080, tr_reg_081; 4,999 / 5,000 vertices padded to 5,120):
``prepare_s`` (pre-processing both shapes: eigenbasis, operators, WKS, orientation tensors;
with a cold cache), ``adapt_200_steps_s`` (one ``adapt`` call of ``steps`` steps in a fresh
process: what a user waits for once the shapes are prepared, the step's compilation
included), ``unsupervised_step_s`` (a step once compiled: the median over the call's 20-step
blocks after the first), ``compile_s`` (the first block's excess over 20 such steps), ``adapt_steps_warm_s`` (the
steps alone) and ``total_s`` (preparation included). The peer in the same run is a supervised training step on the same pair and
model (``supervised_step_s``): the unsupervised step's cost is stated as a ratio to it,
since the machine is shared and absolute times drift with its load (recorded).

Writes ``benchmarks/results/adapt.json``.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", default="dfmjax/pretrained/faust_wks")
    ap.add_argument("--data_root", default=os.path.join(REPO, "..", "shared", "data", "FAUST_r"))
    ap.add_argument("--pair", default="tr_reg_080,tr_reg_081")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "adapt.json"))
    args = ap.parse_args()

    from dfmjax import cache

    cache.set_cache_dir(tempfile.mkdtemp(prefix="bench-adapt-"))  # cold: preparation is part of the cost
    import dataclasses

    import jax
    import jax.numpy as jnp
    import numpy as np

    from _common import run_info, write_result
    from dfmjax.adapt import AdaptConfig, adapt
    from dfmjax.batching import bank_from_meshes, build_bank
    from dfmjax.checkpoint import load_params
    from dfmjax.datasets import ShapeDataset
    from dfmjax.train import device_bank, make_bank_step, make_optimizer
    from dfmjax.unsupervised import orientation_tensor

    cfg, params, step = load_params(args.checkpoint)
    ds = ShapeDataset(args.data_root)
    names = args.pair.split(",")
    meshes = [ds.mesh(n) for n in names]
    t0 = time.time()
    bank = bank_from_meshes(meshes, cfg.model, orient_fn=orientation_tensor)
    prepare_s = time.time() - t0

    # cold: a fresh process's first adaptation (the step's jit compilation included), then the
    # same again with the compiled step reused (adapt keeps it per config), for the step cost
    from dfmjax import adapt as adapt_mod

    adapt_mod._adapt_step.cache_clear()
    stamps = []  # wall time at every 20th step (adapt's log callback), for the step cost
    t0 = time.time()
    _, losses = adapt(cfg.model, params, bank, AdaptConfig(steps=args.steps), progress=False,
                      log=lambda _msg: stamps.append(time.time()))
    cold_s = time.time() - t0
    if len(stamps) >= 3:  # median over the 20-step blocks after the first (which holds the compile)
        per_step = float(np.median(np.diff(stamps))) / 20.0
        compile_s = max(stamps[0] - t0 - 20 * per_step, 0.0)
    else:
        per_step, compile_s = cold_s / args.steps, float("nan")

    # peer: the supervised step on the same pair and model (device bank, same jit path)
    sup_bank = build_bank(ds, names, cfg.model, progress=False)
    tcfg = dataclasses.replace(cfg, loss="supervised", batch_pairs=1, augment=False, steps=args.steps)
    opt = make_optimizer(tcfg)
    fn = make_bank_step(tcfg, opt)
    db = device_bank(sup_bank, tcfg)
    st = opt.init(params)
    idx = jnp.asarray(np.array([[0, 1]], np.int32))
    jax.block_until_ready(fn(params, st, db, idx, jax.random.PRNGKey(0)))
    t0 = time.time()
    n_sup = 20
    for i in range(n_sup):
        jax.block_until_ready(fn(params, st, db, idx, jax.random.PRNGKey(i)))
    sup_step = (time.time() - t0) / n_sup

    res = dict(
        info=run_info(), checkpoint=os.path.relpath(os.path.abspath(args.checkpoint), REPO), checkpoint_step=step,
        pair=names, n_vertices=[m.n_vertices for m in meshes], steps=args.steps,
        prepare_s=round(prepare_s, 2), compile_s=round(compile_s, 2), unsupervised_step_s=round(per_step, 4),
        adapt_200_steps_s=round(cold_s, 1) if args.steps == 200 else None,
        adapt_steps_s=round(cold_s, 1), adapt_steps_warm_s=round(per_step * args.steps, 1),
        total_s=round(prepare_s + cold_s, 1),
        supervised_step_s=round(sup_step, 4), unsupervised_over_supervised=round(per_step / sup_step, 2),
        loss_first=float(losses[0]), loss_last=float(losses[-1]), target_s=120.0,
    )
    res["target_met"] = res["adapt_steps_s"] <= 120.0
    print(f"prepare {prepare_s:.1f} s, compile {compile_s:.1f} s, {per_step * 1000:.0f} ms/step "
          f"({res['unsupervised_over_supervised']}x a supervised step), {args.steps} steps: {res['adapt_steps_s']} s "
          f"(target 120 s), with preparation {res['total_s']} s; load {res['info']['load_average']}")
    write_result(args.out, res)


if __name__ == "__main__":
    main()
