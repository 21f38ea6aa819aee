r"""Carve a sub-collection out of a dataset root, with its own train/test split.

  python experiments/make_subset.py --data_root ../shared/data/TOSCA_animals \
      --train horse0,horse5,horse6,horse7 --test horse10,horse14,horse15,horse17 \
      --out runs/horses_clean

writes ``<out>/shapes/`` with symbolic links to the named meshes and their ``corres/``
files (nothing is copied, the source stays read-only), ``<out>/train.txt`` and
``<out>/test.txt``, so that ``train.py`` / ``evaluate.py`` read it like any dataset root
(``split="train"``, ``--pairs test``); ``--val`` also writes ``<out>/val.txt`` (the
model-selection shapes: split ``val``, and ``fit`` = the other training shapes). Where the source root lists its test pairs
(``test_pairs.txt``, as TOSCA_animals does: pairs within a species), the ones between two
test shapes go to ``<out>/test_pairs.txt`` (``evaluate.py --pairs <out>/test_pairs.txt``).
``--notrain_labels`` links no ground-truth file of a training shape, so that a run on the
subset shows it reads none (unsupervised training). Names are checked before anything is
written.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("data_root", None, "Source dataset root. Required.")
flags.DEFINE_list("train", [], "Training shape names.")
flags.DEFINE_list("test", [], "Test shape names.")
flags.DEFINE_list("val", [], "Model-selection shape names (must be training shapes): written to val.txt, so that "
                  "split 'val' is these and split 'fit' the other training shapes.")
flags.DEFINE_bool("train_labels", True, "Link the training shapes' ground-truth (corres/) files.")
flags.DEFINE_string("out", None, "Output root (created; must be empty or hold an earlier subset). Required.")


def main(argv):
    from dfmjax import preflight
    from dfmjax.cache import atomic_write_text
    from dfmjax.datasets import ShapeDataset, link_shape, read_pairs

    cli.start(argv, None)
    for f in ("data_root", "out"):
        if not getattr(FLAGS, f):
            raise preflight.problem("missing flag", f"--{f}", "required")
    if not FLAGS.train or not FLAGS.test:
        raise preflight.problem("missing flag", "--train/--test", "name at least one shape in each")
    both = set(FLAGS.train) & set(FLAGS.test)
    if both:
        raise preflight.problem("bad split", "--train/--test", f"in both: {', '.join(sorted(both))}")
    stray = set(FLAGS.val) - set(FLAGS.train)
    if stray:
        raise preflight.problem("bad split", "--val", f"not training shapes: {', '.join(sorted(stray))}")
    ds = ShapeDataset(FLAGS.data_root)
    names = list(FLAGS.train) + list(FLAGS.test)
    missing = [n for n in names if n not in ds.names]
    if missing:
        raise preflight.problem("unknown shape", FLAGS.data_root, f"no shape named {', '.join(missing)}")
    preflight.check_output_dir(FLAGS.out, "--out")
    shapes = os.path.join(FLAGS.out, "shapes")
    labelled = set(names if FLAGS.train_labels else FLAGS.test)
    for n in names:
        link_shape(ds, n, shapes, labels=n in labelled)
    atomic_write_text(os.path.join(FLAGS.out, "train.txt"), "".join(n + "\n" for n in FLAGS.train))
    atomic_write_text(os.path.join(FLAGS.out, "test.txt"), "".join(n + "\n" for n in FLAGS.test))
    val_path = os.path.join(FLAGS.out, "val.txt")
    if FLAGS.val:
        atomic_write_text(val_path, "".join(n + "\n" for n in FLAGS.val))
    elif os.path.exists(val_path):
        os.remove(val_path)
    listed = os.path.join(FLAGS.data_root, "test_pairs.txt")
    note = ""
    if os.path.isfile(listed):
        test = set(FLAGS.test)
        kept = [(a, b) for a, b in read_pairs(listed) if a in test and b in test]
        atomic_write_text(os.path.join(FLAGS.out, "test_pairs.txt"), "".join(f"{a}\t{b}\n" for a, b in kept))
        note = f", {len(kept)} of the source's listed test pairs"
    print(f"wrote {FLAGS.out}: {len(FLAGS.train)} training and {len(FLAGS.test)} test shapes{note} "
          f"(links to {ds.mesh_dir}{'' if FLAGS.train_labels else '; no training labels'})")


if __name__ == "__main__":
    cli.run(main)
