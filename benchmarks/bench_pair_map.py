"""How a training step maps its pairs: gradients accumulated over a scan, ``jax.lax.map``, ``jax.vmap``.

    python benchmarks/bench_pair_map.py

The same step of this tree (:func:`dfmjax.train_step.bank_step_fn`), compiled once per
``pair_map`` form (:data:`dfmjax.train_step.PAIR_MAPS`: ``accumulate``, the default on one device,
each pair's loss and gradient in turn summed in a scan's carry; ``scan``, the loss mapped by
:func:`jax.lax.map` and differentiated as a whole; ``vmap``), on the same bank, pairs and
keys, the forms
alternating ``--rounds`` times in one process so that the machine's load hits all alike:

* ``supervised_b4``: ``experiments/configs/faust_cpu.py`` (DiffusionNet CPU preset, xyz input,
  4 pairs a step, augmentation on) on 8 FAUST_r training shapes (tr_reg_000-007);
* ``unsupervised_b1``: a test-time adaptation step (:func:`dfmjax.adapt.adapt_train_config`:
  the unsupervised loss, 1 pair a step) of the shipped ``faust_wks`` model on tr_reg_080/081;
* ``kpconv_cpu_b4`` and ``kpconv_paper_b4`` (only with ``--cases``): ``faust_cpu.py`` with the
  KPConv CPU preset (as ``train.py --backbone kpconv``), and ``experiments/configs/faust_paper.py``
  (KPConv, the paper's preset), 4 pairs a step, on the same 8 shapes.

Steps are timed after their compilation (median of ``--steps``). Pre-processing comes from
the cache and is not timed. Writes ``benchmarks/results/pair_map.json``
(``speedup_accumulate_over_scan`` and ``speedup_accumulate_over_vmap`` per case).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def time_steps(cfg, bank, params, n_steps: int, rounds: int = 2):
    """``{pair_map: [median step seconds per round]}`` and ``{pair_map: [first-call seconds]}``."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from dfmjax.train import PAIR_MAPS, bank_step_fn, commit_state, device_bank, make_optimizer, step_pairs

    opt = make_optimizer(cfg)
    db = device_bank(bank, cfg)
    n = len(bank.names)
    out = {m: [] for m in PAIR_MAPS}
    compile_s = {m: [] for m in PAIR_MAPS}
    for _ in range(rounds):
        for seq in PAIR_MAPS:
            fn = jax.jit(bank_step_fn(cfg, opt, pair_map=seq))
            p, st = commit_state((params, opt.init(params)))
            t0 = time.time()
            jax.block_until_ready(fn(p, st, db, jnp.asarray(step_pairs(n, cfg, 1)), jax.random.PRNGKey(1)))
            compile_s[seq].append(time.time() - t0)
            ts = []
            for s in range(2, 2 + n_steps):
                idx = jnp.asarray(step_pairs(n, cfg, s))
                t0 = time.time()
                jax.block_until_ready(fn(p, st, db, idx, jax.random.PRNGKey(s)))
                ts.append(time.time() - t0)
            out[seq].append(float(np.median(ts)))
            print(f"  {seq}: first call {compile_s[seq][-1]:.1f} s, step {1000 * out[seq][-1]:.0f} ms",
                  flush=True)
    return out, compile_s


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data_root", default=os.path.join(REPO, "..", "shared", "data", "FAUST_r"))
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--rounds", type=int, default=2, help="alternations of the two forms")
    ap.add_argument("--cases", default="supervised_b4,unsupervised_b1",
                    help="supervised_b4, unsupervised_b1, kpconv_cpu_b4, kpconv_paper_b4")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "pair_map.json"))
    args = ap.parse_args()

    import jax
    import numpy as np

    from _common import run_info, write_result
    from dfmjax.adapt import AdaptConfig, adapt_train_config
    from dfmjax.batching import bank_from_meshes, build_bank
    from dfmjax.checkpoint import load_params
    from dfmjax.cli import load_config_file
    from dfmjax.datasets import ShapeDataset
    from dfmjax.model import init_params
    from dfmjax.unsupervised import orientation_tensor

    ds = ShapeDataset(args.data_root)
    cases = {}
    chosen = args.cases.split(",")
    unknown = set(chosen) - {"supervised_b4", "unsupervised_b1", "kpconv_cpu_b4", "kpconv_paper_b4"}
    if unknown:
        raise SystemExit(f"--cases: unknown {sorted(unknown)}")

    for name, config in (("supervised_b4", "faust_cpu.py"), ("kpconv_cpu_b4", "faust_cpu.py"),
                         ("kpconv_paper_b4", "faust_paper.py")):
        if name not in chosen:
            continue
        print(f"{name} ({config}, 8 shapes)", flush=True)
        cfg = dataclasses.replace(load_config_file(os.path.join(REPO, "experiments", "configs", config)),
                                  data_root=args.data_root)
        if name == "kpconv_cpu_b4":  # what train.py --backbone kpconv makes of the config
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, backbone="kpconv",
                                                                     backbone_cfg=(("preset", "cpu"),)))
        bank = build_bank(ds, [f"tr_reg_{i:03d}" for i in range(8)], cfg.model, progress=False)
        params = init_params(jax.random.PRNGKey(0), cfg.model, {k: v[0] for k, v in bank.records.items()})
        cases[name] = (cfg, time_steps(cfg, bank, params, args.steps, args.rounds))

    if "unsupervised_b1" in chosen:
        print("unsupervised_b1 (adaptation step of faust_wks, tr_reg_080/081)", flush=True)
        mcfg_run, params, _ = load_params(os.path.join(REPO, "dfmjax", "pretrained", "faust_wks"))
        tcfg = adapt_train_config(mcfg_run.model, AdaptConfig())
        bank = bank_from_meshes([ds.mesh("tr_reg_080"), ds.mesh("tr_reg_081")], tcfg.model,
                                orient_fn=orientation_tensor)
        cases["unsupervised_b1"] = (tcfg, time_steps(tcfg, bank, params, args.steps, args.rounds))

    res = {"info": run_info(), "steps_timed": args.steps, "rounds": args.rounds, "cases": {},
           "speedup_accumulate_over_scan": {}, "speedup_accumulate_over_vmap": {}}
    for name, (cfg, (t, c)) in cases.items():
        med = {m: float(np.median(v)) for m, v in t.items()}
        res["cases"][name] = {"batch_pairs": cfg.batch_pairs, "loss": cfg.loss,
                              **{f"{m}_step_s": round(v, 4) for m, v in med.items()},
                              "rounds_s": {m: [round(x, 4) for x in v] for m, v in t.items()},
                              "first_call_s": {m: [round(x, 1) for x in v] for m, v in c.items()}}
        acc = med["accumulate"]
        res["speedup_accumulate_over_scan"][name] = round(med["scan"] / acc, 2)
        res["speedup_accumulate_over_vmap"][name] = round(med["vmap"] / acc, 2)
        print(f"{name}: " + ", ".join(f"{m} {1000 * v:.0f} ms" for m, v in med.items()) + " a step: accumulate "
              f"{med['scan'] / acc:.2f}x over scan, {med['vmap'] / acc:.2f}x over vmap")
    write_result(args.out, res)


if __name__ == "__main__":
    main()
