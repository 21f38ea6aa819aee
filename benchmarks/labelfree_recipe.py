"""The unsupervised recipe chosen without labels: each run's label-free loss on held-back shapes.

    python benchmarks/labelfree_recipe.py

The label-free validation (:func:`dfmjax.evaluation.make_label_free_validation_fn`, 16 pairs of
tr_reg_070-079 from the unlabelled copy ``runs/faust_unlabelled``; see
``experiments/configs/faust_unsup_mirror_labelfree.py``) of the two-branch ``faust_unsup`` and the
mirror-branch ``faust_unsup_mirror`` at their step 1,000. Lower is better. Writes
``benchmarks/results/labelfree_recipe.json``.
"""

import dataclasses
import json
import os
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

from dfmjax.cache import atomic_write_text  # noqa: E402
from dfmjax.datasets import ShapeDataset  # noqa: E402
from dfmjax.evaluation import make_label_free_validation_fn  # noqa: E402
from dfmjax.train import load_params  # noqa: E402

ROOT = "runs/faust_unlabelled"
RUNS = ("benchmarks/runs/faust_unsup", "benchmarks/runs/faust_unsup_mirror")


def main():
    ds = ShapeDataset(ROOT)
    out = {"command": "python benchmarks/labelfree_recipe.py", "data_root": ROOT, "n_val_pairs": 16, "runs": {}}
    for run in RUNS:
        cfg, params, step = load_params(run)
        cfg = dataclasses.replace(cfg, n_val_pairs=16, data_root=ROOT)
        fn = make_label_free_validation_fn(cfg, ds, ds.split("val"))
        out["runs"][run] = {"step": step, **fn(params, step)}
        print(run, out["runs"][run], flush=True)
    atomic_write_text(os.path.join(REPO, "benchmarks", "results", "labelfree_recipe.json"), json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
