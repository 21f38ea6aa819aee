r"""Which refinement of the six maps: ZoomOut per map against the symmetry-aware variants.

Usage:
  python experiments/refine_ablation.py --checkpoint benchmarks/runs/faust_wks \
      --data_root ../shared/data/FAUST_r --split val --n_pairs 20 \
      --out benchmarks/results/refine_ablation.json

Model selection only: the pairs come from a split the checkpoint was not trained on
(``val``: tr_reg_070-079), never from ``test``. Every variant refines the SAME raw maps
of the same pairs and is scored on the same landmark rows (``--n_landmarks`` fixed
template rows, truncated exact geodesic rows as in training's validation), so the
differences are paired. The variants are :class:`dfmjax.refine.RefineConfig` s:

  zoomout               the protocol: each map on its own, 30 -> 100, step 1
  involutive_self       the self maps kept involutions while refining
  sym_direct_then_self  symmetric_ab = self_b o direct_ab (refined parts)
  sym_self_then_direct  symmetric_ab = direct_ab o self_a
  sub2000 / sub1000     iterations on 2000 / 1000 farthest-point samples (speed)
  k150                  ZoomOut to 150 eigenfunctions
  step5                 5 eigenfunctions added per iteration (14 iterations, not 70)
  sub2000_step5 / _step2  both speed levers at once (what a faster Matcher.FAST would be)
  bijective             each map refined with its inverse (zoomout_bijective)
  features<w>[_step5]   feature-guided ZoomOut: the network's per-vertex features, weight w
                        (0.35, 0.5, 0.7, 1.0), in every point-map step (RefineConfig.feature_weight)
  features05_step5_invself / _sym_ds / _sym_sd
                        feature-guided, with the self maps kept involutions / and the symmetric
                        maps composed from the refined direct and self maps (both orders)
  features<w>_step5_invself  the same with the self maps kept involutions (w = 0.7, 1.0, 1.5, 2.0)
  features05_step5_self10inv  each map kind at its own weight: the self maps at 1.0, kept
                        involutions, the others at 0.5 (RefineConfig.self_feature_weight)
  features05_step5_self10inv_from<k>  the same, started from each network map's leading
                        k x k block (k = 20, 30, 40; RefineConfig.k_start): for a network with a
                        larger layer (faust_wks_point_10k_k50)
  features05_step5_self10inv_sympair / _pair  the same, the symmetric maps / the direct and
                        symmetric maps then re-chosen as medoids of the pair's own routes
                        (RefineConfig.pair_consensus)
  features05_step5_self10inv_sympair_selfpair  ..._sympair with the self maps re-chosen too,
                        as medoids of themselves and their two round trips through the partner
  readout<w>            no ZoomOut iteration: the raw maps' single nearest-neighbour read-out at
                        the network's k = 30, with the per-vertex features at weight w (0.25, 0.5,
                        1.0) beside the spectral embedding (RefineConfig(k_end=30, feature_weight=w))

The default ``--variants`` are the first five; the variants share every ZoomOut they
have in common (``refine_six(memo=...)``), and "seconds" is the time of the ZoomOuts a
variant added, so a composed variant costs only what it did not share.

Per-pair records (every variant's errors and ZoomOut time) go to ``<out>.partial/`` as
they finish; a rerun resumes; the JSON and a Markdown table (``<out stem>.md``) are
written at the end. ``--from_records`` re-renders them from the committed records.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli
from dfmjax.reporting import markdown_table

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Training workdir or its checkpoints/<step> folder. Required.")
flags.DEFINE_string("data_root", None, "Dataset root. Required.")
flags.DEFINE_string("split", "val", "Split the pairs are drawn from (never 'test').")
flags.DEFINE_integer("n_pairs", 20, "Ordered pairs drawn from the split (fixed seed).")
flags.DEFINE_integer("n_landmarks", 500, "Template rows scored (0: all).")
flags.DEFINE_list("variants", None, "Variants to run (default: DEFAULT_VARIANTS).")
flags.DEFINE_string("out", None, "Output JSON. Required.")
flags.DEFINE_string("ensemble_with", None, "A second checkpoint: every variant then refines the two networks' "
                    "mean functional maps (cut to the smaller k) with both networks' per-vertex features as guides "
                    "(the raw errors stay the first network's).")
flags.DEFINE_bool("from_records", False, "Only re-render the JSON/Markdown from the records in <out>.records/.")
flags.DEFINE_integer("seed", 0, "Seed of the pair draw.")
flags.DEFINE_string("cache_dir", None, "Pre-processing cache directory.")
flags.DEFINE_bool("progress", True, "Progress bars.")


def variants():
    from dfmjax.refine import RefineConfig

    return {
        "zoomout": RefineConfig(),
        "involutive_self": RefineConfig(involutive_self=True),
        "sym_direct_then_self": RefineConfig(involutive_self=True, symmetric="direct_then_self"),
        "sym_self_then_direct": RefineConfig(involutive_self=True, symmetric="self_then_direct"),
        "sub2000": RefineConfig(n_samples=2000),
        "sub1000": RefineConfig(n_samples=1000),
        "k150": RefineConfig(k_end=150),
        "step5": RefineConfig(step=5),
        "sub2000_step5": RefineConfig(n_samples=2000, step=5),
        "sub2000_step2": RefineConfig(n_samples=2000, step=2),
        "bijective": RefineConfig(bijective=True),
        "features035_step5": RefineConfig(step=5, feature_weight=0.35),
        "features05_step5": RefineConfig(step=5, feature_weight=0.5),
        "features07_step5": RefineConfig(step=5, feature_weight=0.7),
        "features10_step5": RefineConfig(step=5, feature_weight=1.0),
        "features05": RefineConfig(feature_weight=0.5),
        "features05_step5_k150": RefineConfig(k_end=150, step=5, feature_weight=0.5),
        "features05_step5_k200": RefineConfig(k_end=200, step=5, feature_weight=0.5),
        "features05_step5_invself": RefineConfig(step=5, feature_weight=0.5, involutive_self=True),
        "features07_step5_invself": RefineConfig(step=5, feature_weight=0.7, involutive_self=True),
        "features10_step5_invself": RefineConfig(step=5, feature_weight=1.0, involutive_self=True),
        "features15_step5_invself": RefineConfig(step=5, feature_weight=1.5, involutive_self=True),
        "features20_step5_invself": RefineConfig(step=5, feature_weight=2.0, involutive_self=True),
        # each map kind at its own weight (chosen on faust_wks_point_10k: refine_point10k_selfw.md)
        "features05_step5_self10inv": RefineConfig(step=5, feature_weight=0.5, self_feature_weight=1.0,
                                                   involutive_self=True),
        **{f"features05_step5_self10inv_from{k}": RefineConfig(step=5, feature_weight=0.5, self_feature_weight=1.0,
                                                               involutive_self=True, k_start=k)
           for k in (20, 30, 40)},
        # the symmetric maps (and the direct maps) re-chosen as medoids of the pair's own routes
        "features05_step5_self10inv_sympair": RefineConfig(step=5, feature_weight=0.5, self_feature_weight=1.0,
                                                           involutive_self=True, pair_consensus=("symmetric",)),
        # the same on 2,000 farthest-point samples per shape (speed: the "fast" preset's sampling)
        "features05_step5_self10inv_sympair_sub2000": RefineConfig(step=5, feature_weight=0.5, self_feature_weight=1.0,
                                                                   involutive_self=True, pair_consensus=("symmetric",),
                                                                   n_samples=2000),
        # ... and the self maps too, through the partner (symmetric_ab then direct_ba, and the other way)
        "features05_step5_self10inv_sympair_selfpair": RefineConfig(step=5, feature_weight=0.5, self_feature_weight=1.0,
                                                                    involutive_self=True,
                                                                    pair_consensus=("symmetric", "self")),
        "features05_step5_self10inv_pair": RefineConfig(step=5, feature_weight=0.5, self_feature_weight=1.0,
                                                        involutive_self=True,
                                                        pair_consensus=("direct", "symmetric")),
        "features05_step5_sym_ds": RefineConfig(step=5, feature_weight=0.5, involutive_self=True,
                                                symmetric="direct_then_self"),
        "features05_step5_sym_sd": RefineConfig(step=5, feature_weight=0.5, involutive_self=True,
                                                symmetric="self_then_direct"),
        # no iteration: the raw maps' one nearest-neighbour read-out at k = 30, with the features
        "readout025": RefineConfig(k_end=30, feature_weight=0.25),
        "readout05": RefineConfig(k_end=30, feature_weight=0.5),
        "readout10": RefineConfig(k_end=30, feature_weight=1.0),
    }


DEFAULT_VARIANTS = ("zoomout", "involutive_self", "sym_direct_then_self", "sym_self_then_direct", "sub2000")

KINDS = (("direct", "direct_ab"), ("symmetric", "symmetric_ab"), ("self_symmetry", "self_a"))


def render(records, meta, out):
    """The table of means over pairs (self maps: over the pairs' source shapes, each once)."""
    import json

    import numpy as np

    from dfmjax.cache import atomic_write_text

    names = meta["variants"]
    rows = {}
    for v in names:
        r = {"n_pairs": len(records)}
        for kind, _ in KINDS:
            if kind == "self_symmetry":
                per_shape = {rec["source"]: rec[v][kind] for rec in records}
                r[kind] = float(np.mean(list(per_shape.values())))
                r["n_shapes"] = len(per_shape)
            else:
                r[kind] = float(np.mean([rec[v][kind] for rec in records]))
        r["seconds_per_pair"] = float(np.mean([rec[v]["seconds"] for rec in records]))
        r["config"] = records[0][v]["config"]
        rows[v] = r
    base = rows.get("zoomout")
    js = dict(meta, rows=rows, raw={k: float(np.mean([rec["raw"][k] for rec in records])) for k, _ in KINDS})
    atomic_write_text(out, json.dumps(js, indent=2))
    lines = [f"# Refinement ablation ({meta['split']} split, {len(records)} pairs, {meta['n_landmarks']} "
             f"landmark rows, x100)", "",
             f"Checkpoint `{meta['checkpoint']}`"
             + (f", refined as an ensemble with `{meta['ensemble_with']}` (mean maps, both networks' features); "
                f"raw maps of the first" if meta.get("ensemble_with") else ". Raw maps")
             + f": direct {js['raw']['direct']:.2f}, symmetric "
             f"{js['raw']['symmetric']:.2f}, self-symmetry {js['raw']['self_symmetry']:.2f}.", "",
             f"Command: `{meta['command']}`", ""]

    def cell(v, r, k):
        d = "" if base is None or v == "zoomout" else f" ({100 * (r[k] / base[k] - 1):+.0f}%)"
        return f"{r[k]:.2f}{d}"

    lines.append(markdown_table(["variant", "direct", "symmetric", "self-symmetry", "s / pair (3 maps)"],
                                [[v, *(cell(v, r, k) for k, _ in KINDS), f"{r['seconds_per_pair']:.1f}"]
                                 for v, r in rows.items()], "lllll"))
    atomic_write_text(os.path.splitext(out)[0] + ".md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv):
    import json
    import time

    from dfmjax import preflight
    from dfmjax.errors import DfmError

    cli.start(argv, FLAGS.cache_dir)
    preflight.check_required(FLAGS, "checkpoint", "data_root", "out")
    if FLAGS.split == "test":
        raise preflight.problem("refusing the test split", "--split", "model selection uses a validation split")
    preflight.check_int("--n_pairs", FLAGS.n_pairs, 1)
    preflight.check_int("--n_landmarks", FLAGS.n_landmarks, 0, why="0 scores all rows")
    all_v = variants()
    chosen = FLAGS.variants or list(DEFAULT_VARIANTS)
    unknown = [v for v in chosen if v not in all_v]
    if unknown:
        raise preflight.problem(f"unknown variant(s) {unknown}", "--variants", f"choose from {list(all_v)}")
    preflight.check_output_file(FLAGS.out, "--out")
    rec_dir = FLAGS.out + ".records"
    meta = {"checkpoint": FLAGS.checkpoint, **({"ensemble_with": FLAGS.ensemble_with} if FLAGS.ensemble_with else {}),
            "split": FLAGS.split, "n_landmarks": FLAGS.n_landmarks,
            "variants": chosen, "seed": FLAGS.seed,
            "command": "python experiments/refine_ablation.py " + " ".join(sys.argv[1:]),
            "configs": {v: all_v[v].record() for v in chosen}}

    def load_records():
        if not os.path.isdir(rec_dir):
            return []
        return [json.load(open(os.path.join(rec_dir, f))) for f in sorted(os.listdir(rec_dir)) if f.endswith(".json")]

    if FLAGS.from_records:
        recs = load_records()
        if not recs:
            raise DfmError(f"no records in {rec_dir}")
        meta["command"] = meta["command"].replace(" --from_records", "")
        return render(recs, meta, FLAGS.out)

    import numpy as np
    import jax
    from tqdm import tqdm

    from dfmjax.cache import atomic_write_text
    from dfmjax.datasets import ShapeDataset, landmark_subset
    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.inference import Matcher
    from dfmjax.metrics import landmark_errors
    from dfmjax.records import settings_digest
    from dfmjax.refine import refine_six
    from dfmjax.surface import farthest_point_sample

    ds = ShapeDataset(FLAGS.data_root)
    names = ds.split(FLAGS.split)
    if len(names) < 2:
        raise preflight.problem("fewer than two shapes", "--split", f"{FLAGS.split!r} of {ds.root}")
    rng = np.random.default_rng([FLAGS.seed, 777])
    if FLAGS.n_pairs > len(names) * (len(names) - 1):
        raise preflight.problem("more pairs than the split has", "--n_pairs", f"{len(names)} shapes")
    pairs = []
    while len(pairs) < FLAGS.n_pairs:
        i, j = rng.choice(len(names), 2, replace=False)
        if (names[i], names[j]) not in pairs:
            pairs.append((names[i], names[j]))
    k_max = max(all_v[v].k_end for v in chosen)
    matcher = Matcher.from_checkpoint(FLAGS.checkpoint, k_refine=k_max)
    second = Matcher.from_checkpoint(FLAGS.ensemble_with, k_refine=k_max) if FLAGS.ensemble_with else None
    # a record holds the raw maps' errors and one entry per variant (with its config): a rerun
    # with more variants computes only the new ones
    digest = settings_digest(matcher.params, model=matcher.model.to_json(), rows=FLAGS.n_landmarks, v=2,
                             **({} if second is None else
                                {"second": settings_digest(second.params, model=second.model.to_json())}))
    os.makedirs(rec_dir, exist_ok=True)
    rows = landmark_subset(len(ds.landmarks(names[0])), FLAGS.n_landmarks, seed=0) if FLAGS.n_landmarks else None
    prepared, desc, geo, arrays, prepared2, desc2 = {}, {}, {}, {}, {}, {}

    def shape(n):
        if n not in prepared:
            prepared[n] = p = matcher.prepare(ds.mesh(n))
            desc[n] = matcher.descriptors(p)
            # on landmark rows: truncated exact rows, as training's validation
            geo[n] = GeodesicDistances(ds.mesh(n), mode="exact", **({"cutoff": 0.0} if FLAGS.n_landmarks else {}))
            samples = {s: np.asarray(farthest_point_sample(ds.mesh(n).vertices, s), np.int32)
                       for s in {all_v[v].n_samples for v in chosen} if s}
            arrays[n] = {"evecs": jax.numpy.asarray(p.evecs), "mask": p.mask, "mass": p.mass, "samples": samples,
                         "xyz": p.xyz}
            if any(all_v[v].guided for v in chosen):  # per-vertex [Feat1, Feat2]
                arrays[n]["features"] = matcher.vertex_features(p)
            if second is not None:
                p2 = prepared2[n] = second.prepare(ds.mesh(n))
                desc2[n] = second.descriptors(p2)
                if p2.mask.shape != p.mask.shape:
                    raise DfmError(f"{n}: the two networks pad the shape differently")
                if "features" in arrays[n]:  # [F1, F1', F2, F2']: the halves stay halves
                    f, g = np.asarray(arrays[n]["features"]), np.asarray(second.vertex_features(p2))
                    hf, hg = f.shape[1] // 2, g.shape[1] // 2
                    arrays[n]["features"] = jax.numpy.asarray(
                        np.concatenate([f[:, :hf], g[:, :hg], f[:, hf:], g[:, hg:]], axis=1))
        return prepared[n]

    bar = tqdm(pairs, desc="pairs", disable=not FLAGS.progress, file=sys.stderr)
    for a, b in bar:
        path = os.path.join(rec_dir, f"{a}__{b}.json")
        old = json.load(open(path)) if os.path.exists(path) else {}
        if old.get("digest") != digest:
            old = {}
        todo = [v for v in chosen if old.get(v, {}).get("config") != all_v[v].record()]
        if not todo:
            continue
        pa, pb = shape(a), shape(b)
        r = matcher.match_prepared(pa, pb, which=tuple(w for _, w in KINDS), refine=False,
                                   desc_a=desc[a], desc_b=desc[b])
        fmaps = r.fmaps
        if second is not None:  # the mean of the two networks' maps, cut to the smaller k
            r2 = second.match_prepared(prepared2[a], prepared2[b], which=tuple(w for _, w in KINDS), refine=False,
                                       desc_a=desc2[a], desc_b=desc2[b])
            k = min(matcher.model.k, second.model.k)
            fmaps = type(fmaps)(*((np.asarray(x)[:k, :k] + np.asarray(y)[:k, :k]) / 2 for x, y in zip(fmaps, r2.fmaps)))
        rec = dict(old, source=a, target=b, digest=digest)
        gts = {kind: ds.ground_truth(a, a if kind == "self_symmetry" else b, kind, rows=rows) for kind, _ in KINDS}
        geo_t = {"direct": geo[b], "symmetric": geo[b], "self_symmetry": geo[a]}
        n_of = {"direct_ab": pa.n, "symmetric_ab": pa.n, "self_a": pa.n}
        memo = {}
        rec["raw"] = {kind: float(100 * landmark_errors(r.raw[w], gts[kind], geo_t[kind]).mean()) for kind, w in KINDS}
        for v in todo:
            cfg = all_v[v]
            sh = {}
            for key, n in (("a", a), ("b", b)):
                d = dict(arrays[n])
                d["samples"] = d["samples"].get(cfg.n_samples)
                sh[key] = d
            t0 = time.time()
            p2p = refine_six(fmaps, sh, [w for _, w in KINDS], cfg, memo=memo)
            p2p = {w: np.asarray(jax.block_until_ready(m))[: n_of[w]] for w, m in p2p.items()}
            rec[v] = {"seconds": time.time() - t0, "config": cfg.record()}
            rec[v].update({kind: float(100 * landmark_errors(p2p[w], gts[kind], geo_t[kind]).mean())
                           for kind, w in KINDS})
        atomic_write_text(path, json.dumps(rec, indent=1))
        bar.set_postfix(zo=f"{rec.get('zoomout', {}).get('direct', float('nan')):.2f}")
    recs = [json.load(open(os.path.join(rec_dir, f"{a}__{b}.json"))) for a, b in pairs]
    render(recs, meta, FLAGS.out)


if __name__ == "__main__":
    cli.run(main)
