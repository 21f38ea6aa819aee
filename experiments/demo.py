r"""The main job on the embedded default data: generate, train, evaluate, show.

  python experiments/demo.py

1. writes the generated family of bilaterally symmetric articulated shapes
   (dfmjax.synthetic; no download) under the cache directory;
2. trains the dual Siamese network on its training split (config
   experiments/configs/synthetic.py; resumes if interrupted);
3. evaluates the held-out shapes (all ordered test pairs, exact geodesics),
   untrained and trained, and prints the direct, symmetric and self-symmetry
   errors (x100);
4. writes cumulative error curves and a colour-transfer figure.
"""

import dataclasses
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("workdir", "runs/demo", "Run directory (checkpoints, results, figures).")
flags.DEFINE_string("config", os.path.join(os.path.dirname(os.path.abspath(__file__)), "configs", "synthetic.py"),
                    "Config file.")
flags.DEFINE_integer("steps", None, "Training steps (default: the config's).")
flags.DEFINE_integer("n_train", 16, "Generated training shapes.")
flags.DEFINE_integer("n_test", 6, "Generated held-out shapes.")
flags.DEFINE_integer("seed", 0, "Seed of the generated family and of training.")
flags.DEFINE_integer("k_refine", 60, "ZoomOut's final basis size on the small generated shapes.")


def main(argv):
    from dfmjax import synthetic
    from dfmjax.datasets import ShapeDataset
    from dfmjax.evaluation import evaluate
    from dfmjax.inference import Matcher
    from dfmjax.model import init_params
    from dfmjax.batching import build_bank
    from dfmjax.train import train
    from dfmjax.viz import plot_color_transfer, plot_cumulative_curves, vertex_colors
    from dfmjax.cache import atomic_write_text
    import jax

    t0 = time.time()
    root = synthetic.write_family(n_train=FLAGS.n_train, n_test=FLAGS.n_test, seed=FLAGS.seed)
    print(f"[1/4] generated family: {root}")
    cfg = cli.load_config_file(FLAGS.config)
    cfg = dataclasses.replace(cfg, data_root=root, seed=FLAGS.seed, steps=FLAGS.steps or cfg.steps)
    ds = ShapeDataset(root)
    print(f"[2/4] training {cfg.steps} steps ({cfg.model.backbone}) in {FLAGS.workdir}")
    params, _ = train(cfg, FLAGS.workdir, ckpt_every=100, log_every=25, watchdog_s=900)
    pairs = ds.pairs("test")
    print(f"[3/4] evaluating {len(pairs)} held-out pairs (exact geodesics)")
    bank = build_bank(ds, ds.split("train")[:1], cfg.model, with_gt=False, progress=False)
    untrained = init_params(jax.random.PRNGKey(cfg.seed), cfg.model, {k: v[0] for k, v in bank.records.items()})
    res0 = evaluate(Matcher(cfg.model, untrained, k_refine=0), ds, pairs, refine=False, progress=False)
    matcher = Matcher(cfg.model, params, k_refine=FLAGS.k_refine)
    res = evaluate(matcher, ds, pairs, progress=True)
    lm = res.pop("_landmark_errors")
    lm0 = res0.pop("_landmark_errors")
    out_dir = os.path.join(FLAGS.workdir, "results")
    os.makedirs(out_dir, exist_ok=True)
    pngs = []
    for kind in ("direct", "symmetric", "self_symmetry"):
        pngs.append(plot_cumulative_curves(
            {"untrained": lm0["raw"][kind], "trained": lm["raw"][kind], "trained + ZoomOut": lm["zoomout"][kind]},
            os.path.join(out_dir, f"curve_{kind}.png"), title=f"generated family: {kind}"))
    a, b = pairs[0]
    r = matcher.match(ds.mesh(a), ds.mesh(b))
    cb, ca = vertex_colors(ds.mesh(b).vertices), vertex_colors(ds.mesh(a).vertices)
    pngs.append(plot_color_transfer(os.path.join(out_dir, "match.png"), [
        (ds.mesh(b), cb, f"{b} (target)"),
        (ds.mesh(a), cb[r.refined["direct_ab"]], "direct"),
        (ds.mesh(a), cb[r.refined["symmetric_ab"]], "symmetric"),
        (ds.mesh(a), ca[r.refined["self_a"]], "self-symmetry"),
    ]))
    from dfmjax.reporting import code_key

    summary = {"untrained_raw": {k: res0["raw"][k] for k in ("direct", "symmetric", "self_symmetry")},
               "raw": {k: res["raw"][k] for k in ("direct", "symmetric", "self_symmetry")},
               "zoomout": {k: res["zoomout"][k] for k in ("direct", "symmetric", "self_symmetry")},
               "n_pairs": len(pairs), "steps": cfg.steps, "geodesics": res["geodesics"],
               "wall_time_s": time.time() - t0,
               # the per-pair / per-shape records every number above is the mean of
               # (benchmarks/reproduce.py --from_committed re-renders the table from them)
               "records": {"untrained": res0, "trained": res},
               "n_train": FLAGS.n_train, "n_test": FLAGS.n_test, "seed": FLAGS.seed, "k_refine": FLAGS.k_refine,
               "generator_version": synthetic.GENERATOR_VERSION, "code_key": code_key(),
               "command": " ".join(["python"] + sys.argv)}
    atomic_write_text(os.path.join(out_dir, "demo.json"), json.dumps(summary, indent=1))
    print("[4/4] errors on held-out generated shapes (x100, exact geodesics):")
    print(f"  {'':18s} {'direct':>8s} {'symmetric':>10s} {'self-symm':>10s}")
    for name, d in (("untrained", summary["untrained_raw"]), ("trained", summary["raw"]),
                    ("trained + ZoomOut", summary["zoomout"])):
        print(f"  {name:18s} {d['direct']:8.2f} {d['symmetric']:10.2f} {d['self_symmetry']:10.2f}")
    print("figures: " + ", ".join(pngs))
    print(f"results: {os.path.join(out_dir, 'demo.json')}  ({summary['wall_time_s'] / 60:.1f} min)")


if __name__ == "__main__":
    cli.run(main)
