r"""Write the stress sets of issue #18: a dataset's test shapes rotated, scaled and moved, re-wound, resampled.

Usage (from the repository root; 3 min here with one worker on a loaded 2-core machine, nearly all of it
resampling; deterministic by --seed):
  python experiments/make_stress_sets.py --data_root ../shared/data/FAUST_r --out runs/stress --seed 0 --workers 2

writes runs/stress/faust_so3, faust_rigid_scale, faust_flipped and faust_resampled, each a dataset root
(meshes + corres/*.vts, *.sym.vts, masks for resampled copies; train.txt empty, test.txt = the stressed
copies, pairs.txt = each canonical test shape -> the stressed copies of the other test shapes, 380 pairs;
stress.json records every transform). Layout, stresses and pairs: dfmjax/stress_sets.py. Evaluate with
  python experiments/evaluate.py --checkpoint benchmarks/checkpoints/faust --data_root runs/stress/faust_so3 \
      --pairs runs/stress/faust_so3/pairs.txt --out runs/stress/faust_so3.json
(``--pairs test`` instead scores all ordered pairs of stressed copies, both sides stressed; for
faust_resampled that is 100 x 99 pairs.) Rerunning with the same flags is instant; other flags rewrite the sets.
"""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("data_root", "../shared/data/FAUST_r", "Source dataset root (read only).")
flags.DEFINE_string("out", "runs/stress", "Folder that receives one sub-folder per set.")
flags.DEFINE_list("sets", ["so3", "rigid_scale", "flipped", "resampled"], "Stresses to write.")
flags.DEFINE_string("split", "test", "Source split whose shapes are stressed.")
flags.DEFINE_string("prefix", None, "Set-name prefix (default: from the source folder, FAUST_r -> faust).")
flags.DEFINE_integer("seed", 0, "Seed of every random draw.")
flags.DEFINE_list("levels", ["1", "2", "3", "4", "5"], "Resampling levels (1..5).")
flags.DEFINE_enum("pair_levels", "cycle", ["cycle", "all"],
                  "Resampled pairs: one level per ordered pair, cycling (cycle), or every level (all).")
flags.DEFINE_float("scale_min", 0.1, "rigid_scale: smallest scale factor (log-uniform draw).")
flags.DEFINE_float("scale_max", 10.0, "rigid_scale: largest scale factor.")
flags.DEFINE_float("max_translation", 10.0, "rigid_scale: translation radius, in scaled bounding-box diagonals.")
flags.DEFINE_integer("workers", 1, "Processes for resampling.")
flags.DEFINE_string("cache_dir", None, "Cache directory (resampled copies are cached).")
flags.DEFINE_bool("progress", True, "Progress bars.")


def main(argv):
    from dfmjax.errors import DfmError
    from dfmjax.stress_sets import STRESSES, write_stress_set

    cli.start(argv, FLAGS.cache_dir)
    unknown = [s for s in FLAGS.sets if s not in STRESSES]
    if unknown:
        raise DfmError(f"--sets: unknown stress {', '.join(unknown)}; choose from {', '.join(STRESSES)}")
    try:
        levels = [int(x) for x in FLAGS.levels]
    except ValueError:
        raise DfmError(f"--levels must be integers 1..5, got {','.join(FLAGS.levels)}") from None
    for s in FLAGS.sets:
        t0 = time.time()
        d = write_stress_set(FLAGS.data_root, FLAGS.out, s, split=FLAGS.split, seed=FLAGS.seed, prefix=FLAGS.prefix,
                             levels=levels, scale_range=(FLAGS.scale_min, FLAGS.scale_max),
                             max_translation=FLAGS.max_translation, pair_levels=FLAGS.pair_levels,
                             workers=FLAGS.workers, progress=FLAGS.progress)
        print(f"{d} ({time.time() - t0:.1f} s)", flush=True)


if __name__ == "__main__":
    cli.run(main)
