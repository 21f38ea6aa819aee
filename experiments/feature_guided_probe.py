r"""Probe (issue 14, validation split only): ZoomOut whose nearest-neighbour step also sees the
learned per-vertex features.

    python experiments/feature_guided_probe.py --checkpoint benchmarks/runs/faust_wks \
        --data_root ../shared/data/FAUST_r --n_pairs 12 --weights 0,0.25,0.5,0.75 \
        --out benchmarks/results/feature_guided_val.json

A first measurement, kept as a script so that the next step (a ``RefineConfig`` variant in
the library, chosen by ``experiments/refine_ablation.py``) starts from a reproducible number.
Direct map ``p2p_ab`` only, ZoomOut 30 -> 100 at ``--step`` (5: the refine ablation's
``step5``, which scores as the protocol's step 1 there), mass-weighted refits. At each
iteration vertex y of a goes to the vertex x of b that minimises
``|Phi_a[y] - Phi_b[x] C_ba^T|^2 + w^2 |F_a[y] - F_b[x]|^2``, with ``F`` the network's first
branch's per-vertex features, each channel scaled to unit area-weighted mean square and the
whole to the spectral embedding's norm (``sqrt(k_end / D)`` per channel); ``w = 0`` is
plain ZoomOut. Pairs: the refine ablation's draw (seed 0) from ``--split`` (never test);
500 fixed template rows, truncated exact geodesic rows.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", "benchmarks/runs/faust_wks", "Training workdir.")
flags.DEFINE_string("data_root", "../shared/data/FAUST_r", "Dataset root.")
flags.DEFINE_string("split", "val", "Split the pairs are drawn from (never 'test').")
flags.DEFINE_integer("n_pairs", 12, "Ordered pairs drawn from the split (seed 0, as refine_ablation.py).")
flags.DEFINE_list("weights", ["0", "0.25", "0.5", "0.75"], "Feature weights w (0: plain ZoomOut).")
flags.DEFINE_integer("step", 5, "Eigenfunctions added per ZoomOut iteration.")
flags.DEFINE_string("out", "benchmarks/results/feature_guided_val.json", "Output JSON (per-pair records inside).")


def main(argv):
    import json
    import time

    import jax
    import jax.numpy as jnp
    import numpy as np

    from dfmjax import preflight
    from dfmjax.cache import atomic_write_text
    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.inference import Matcher
    from dfmjax.metrics import landmark_errors
    from dfmjax.model import shape_features
    from dfmjax.pointmaps import nn_core

    cli.start(argv, None)
    if FLAGS.split == "test":
        raise preflight.problem("refusing the test split", "--split", "model selection uses a validation split")
    preflight.check_int("--step", FLAGS.step, 1)
    try:
        weights = [float(w) for w in FLAGS.weights]
    except ValueError:
        raise preflight.problem("not numbers", "--weights", ",".join(FLAGS.weights))
    preflight.check_output_file(FLAGS.out, "--out")
    ds = ShapeDataset(FLAGS.data_root)
    names = ds.split(FLAGS.split)
    rng = np.random.default_rng([0, 777])
    pairs = []
    while len(pairs) < FLAGS.n_pairs:
        i, j = rng.choice(len(names), 2, replace=False)
        if (names[i], names[j]) not in pairs:
            pairs.append((names[i], names[j]))
    k_end = 100
    m = Matcher.from_checkpoint(FLAGS.checkpoint, k_refine=k_end)
    k0 = m.model.k
    rows = landmark_subset(len(ds.landmarks(names[0])), 500, seed=0)
    sizes = list(range(k0, k_end, FLAGS.step)) + [k_end]

    @jax.jit
    def guided(C_ba, phi_b, phi_a, mass_a, mask_b, mask_a, f_b, f_a, w):
        """p2p_ab (n_a,) from C_ba (k0, k0) (functions on b -> a), every array padded."""
        C = jnp.zeros((k_end, k_end)).at[:k0, :k0].set(C_ba)
        cols = jnp.arange(k_end)[None]
        for t, k in enumerate(sizes):
            emb_b = jnp.concatenate([phi_b @ C.T, w * f_b], 1)
            emb_a = jnp.concatenate([jnp.where(cols < k, phi_a, 0.0), w * f_a], 1)
            p2p = nn_core(emb_b, emb_a, mask_b)
            if t + 1 < len(sizes):
                on = cols < sizes[t + 1]
                C = jnp.where(on.T, (phi_a * (mass_a * mask_a)[:, None]).T @ jnp.where(on, phi_b[p2p], 0.0), 0.0)
        return p2p

    def features(P):
        f1, _ = shape_features(m.params, m.model, jax.tree_util.tree_map(jnp.asarray, P.record))
        f = np.asarray(f1)[: len(P.mask)] * P.mask[:, None]
        ms = (P.mass[:, None] * f ** 2).sum(0) / P.mass.sum()
        return (f / np.sqrt(ms + 1e-12) * np.sqrt(k_end / f.shape[1])).astype(np.float32)

    records = []
    for a, b in pairs:
        t0 = time.time()
        A, B = m.prepare(ds.mesh(a)), m.prepare(ds.mesh(b))
        r = m.match_prepared(A, B, which=("direct_ab",), refine=False)
        gt = ds.ground_truth(a, b, "direct", rows=rows)
        geo = GeodesicDistances(ds.mesh(b), mode="exact", cutoff=0.0)
        rec = {"source": a, "target": b, "raw": float(100 * landmark_errors(r.raw["direct_ab"], gt, geo).mean())}
        fa, fb = features(A), features(B)
        for w in weights:
            p = guided(jnp.asarray(r.fmaps.direct_nm), jnp.asarray(B.evecs[:, :k_end]), jnp.asarray(A.evecs[:, :k_end]),
                       jnp.asarray(A.mass), jnp.asarray(B.mask), jnp.asarray(A.mask), jnp.asarray(fb), jnp.asarray(fa), w)
            rec[f"w{w:g}"] = float(100 * landmark_errors(np.asarray(p)[: A.n], gt, geo).mean())
        records.append(rec)
        print(a, b, " ".join(f"{k}={v:.2f}" for k, v in rec.items() if k not in ("source", "target")),
              f"{time.time() - t0:.0f}s", flush=True)
    mean = {k: float(np.mean([r[k] for r in records])) for k in records[0] if k not in ("source", "target")}
    better = {k: int(sum(r[k] < r["w0"] for r in records)) for k in mean if k.startswith("w") and k != "w0"}
    out = {"command": "python experiments/feature_guided_probe.py " + " ".join(sys.argv[1:]),
           "checkpoint": FLAGS.checkpoint, "split": FLAGS.split, "step": FLAGS.step, "k_end": k_end,
           "map": "direct_ab", "errors": "x100, 500 fixed template rows, exact geodesics",
           "mean": mean, "pairs_better_than_w0": better, "n_pairs": len(records), "per_pair": records}
    atomic_write_text(FLAGS.out, json.dumps(out, indent=1))
    print("mean", " ".join(f"{k}={v:.2f}" for k, v in mean.items()), "better than w0:", better)


if __name__ == "__main__":
    cli.run(main)
