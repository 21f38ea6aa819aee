r"""Add randomly deformed copies of a dataset root's fitting shapes: deformation augmentation.

  python experiments/make_deformed.py --data_root runs/faust_unseen_poses \
      --out runs/faust_unseen_poses_deform --copies 4

writes ``<out>/shapes/`` with links to every mesh of the source root and its ``corres/``
files, plus ``<name>_d<j>.off`` for ``j < --copies`` and every shape of the source's ``fit``
split (training minus validation; ``--split train``: every training shape): the shape under
:func:`dfmjax.deform.smooth_deformation` with seed ``(--seed, shape index, j)``, the same
vertices in the same order and the same faces, so its ground-truth files are links to the
source shape's. ``train.txt`` lists the source's training shapes and the copies; ``val.txt``
and ``test.txt`` hold the source's validation and test splits (by its files or FAUST_r's
protocol) and ``test_pairs.txt`` is the source's. Test shapes are never deformed, validation
shapes only with ``--split train``. The per-copy edge strain goes to ``<out>/deformations.json``.
A finished copy is not redone, so a killed run resumes.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("data_root", None, "Source dataset root (with train.txt; val.txt optional). Required.")
flags.DEFINE_string("out", None, "Output root (created; may hold an earlier run of this script). Required.")
flags.DEFINE_enum("split", "fit", ["fit", "train"], "Which shapes get copies: 'fit' (training minus validation, "
                  "for model selection) or 'train' (every training shape, for the final retraining on all of them).")
flags.DEFINE_integer("copies", 4, "Deformed copies of each fitting shape.")
flags.DEFINE_integer("seed", 0, "Seed of the deformations.")
flags.DEFINE_float("amplitude", 0.04, "Std of the low-frequency displacement's coefficients (unit-area scale).")
flags.DEFINE_integer("n_balls", 2, "Local scalings per copy.")


def main(argv):
    import json

    import numpy as np

    from dfmjax import preflight
    from dfmjax.cache import atomic_write_text
    from dfmjax.datasets import ShapeDataset, link_shape
    from dfmjax.deform import DeformConfig, smooth_deformation
    from dfmjax.mesh import load_mesh, save_off
    from tqdm import tqdm

    cli.start(argv, None)
    for f in ("data_root", "out"):
        if not getattr(FLAGS, f):
            raise preflight.problem("missing flag", f"--{f}", "required")
    if FLAGS.copies < 1:
        raise preflight.problem("bad flag value", "--copies", f"{FLAGS.copies}: must be at least 1")
    preflight.check_output_dir(FLAGS.out, "--out")
    ds = ShapeDataset(FLAGS.data_root)
    fit = ds.split(FLAGS.split)
    cfg = DeformConfig(amplitude=FLAGS.amplitude, n_balls=FLAGS.n_balls)
    shapes = os.path.join(FLAGS.out, "shapes")
    for n in ds.names:
        link_shape(ds, n, shapes)
    record = os.path.join(FLAGS.out, "deformations.json")
    done = {}  # copy name -> its stats: an earlier run's, then this one's
    if os.path.isfile(record):
        with open(record) as fh:
            done = json.load(fh).get("copies", {})
    copies = []
    jobs = [(i, n, j) for i, n in enumerate(fit) for j in range(FLAGS.copies)]
    for i, n, j in tqdm(jobs, desc="deformed copies", file=sys.stderr):
        name = f"{n}_d{j}"
        path = os.path.join(shapes, name + ".off")
        if not os.path.isfile(path):  # a copy an earlier run wrote is kept as it is
            mesh, done[name] = smooth_deformation(ds.mesh(n), (FLAGS.seed, i, j), cfg)
            save_off(path, mesh.replace(name=name))
        link_shape(ds, n, shapes, mesh=False, as_name=name)
        copies.append(name)
    strain = [v["edge_strain"] for v in done.values()]
    atomic_write_text(record, json.dumps({"config": {**vars(cfg), "seed": FLAGS.seed, "copies": FLAGS.copies},
                                       "mean_edge_strain": float(np.mean(strain)) if strain else None,
                                       "copies": done}, indent=1) + "\n")
    atomic_write_text(os.path.join(FLAGS.out, "train.txt"), "".join(x + "\n" for x in ds.split("train") + copies))
    for which in ("val", "test"):  # the source's splits, written out (the copies' names would change its rules)
        atomic_write_text(os.path.join(FLAGS.out, which + ".txt"), "".join(x + "\n" for x in ds.split(which)))
    pairs = os.path.join(ds.root, "test_pairs.txt")
    if os.path.isfile(pairs):
        atomic_write_text(os.path.join(FLAGS.out, "test_pairs.txt"), open(pairs).read())
    load_mesh(os.path.join(shapes, copies[-1] + ".off"))  # the last copy reads back as a valid mesh
    mean = f"{np.mean(strain):.3f}" if strain else "n/a"
    print(f"wrote {FLAGS.out}: {len(copies)} deformed copies of {len(fit)} '{FLAGS.split}' shapes "
          f"(mean edge strain {mean}), {len(ds.names)} source shapes linked")


if __name__ == "__main__":
    cli.run(main)
