r"""Pre-compute (and cache) what a dataset needs: eigenbases, and exact geodesics on demand.

Usage:
  python experiments/prepare.py --data_root ../shared/data/FAUST_r --k 128 --geodesics test --workers 2

  python experiments/prepare.py --data_root ../shared/data/FAUST_r --perturb_out runs/faust_perturbed \
      --perturb_kinds noise,holes --perturb_levels 1,3,5

writes a perturbed copy of a dataset first (dfmjax.perturb_dataset) and prepares that copy.

Everything lands in the content-keyed cache (--cache_dir, $DFMJAX_CACHE or
~/.cache/dfmjax), written atomically, so concurrent or interrupted runs are safe
and a second run is instant.
"""

import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("data_root", None, "Dataset root in the off + corres/*.vts layout. Required.")
flags.DEFINE_integer("k", 128, "Eigenpairs per shape (of the unit-area shape).")
flags.DEFINE_enum("geodesics", "none", ["none", "test", "train", "all"],
                  "Which split's exact geodesics to pre-compute (the local matrix of each shape, and the "
                  "full rows of its ground-truth landmark vertices with --landmark_rows).")
flags.DEFINE_bool("landmark_rows", False, "Also pre-compute full geodesic rows from every landmark vertex (slow).")
flags.DEFINE_integer("workers", 1, "Processes (default 1; use the number of cores for a big dataset).")
flags.DEFINE_string("cache_dir", None, "Cache directory.")
flags.DEFINE_string("perturb_out", None, "Write a perturbed copy of --data_root here (same layout, dropped landmarks "
                    "masked: see dfmjax/perturb_dataset.py), then prepare that copy.")
flags.DEFINE_list("perturb_kinds", None, "Perturbation kinds for --perturb_out (default: all of dfmjax.perturb.KINDS).")
flags.DEFINE_list("perturb_levels", ["1", "2", "3", "4", "5"], "Perturbation levels (1..5) for --perturb_out.")
flags.DEFINE_integer("perturb_seed", 0, "Seed of the perturbations for --perturb_out.")


def _basis_job(args):
    root, name, k, cache_dir = args
    from dfmjax import cache
    from dfmjax.datasets import ShapeDataset

    if cache_dir:
        cache.set_cache_dir(cache_dir)
    ShapeDataset(root).basis(name, k)
    return name


def _geodesic_job(args):
    root, name, rows, cache_dir = args
    import numpy as np
    from dfmjax import cache
    from dfmjax.datasets import ShapeDataset
    from dfmjax.geodesic import GeodesicDistances

    if cache_dir:
        cache.set_cache_dir(cache_dir)
    ds = ShapeDataset(root)
    g = GeodesicDistances(ds.mesh(name))
    g.pairwise(np.zeros(1, int), np.zeros(1, int))  # builds and caches the local matrix
    if rows:
        g.rows(np.unique(np.concatenate([ds.landmarks(name), ds.sym_landmarks(name)])))
    return name


def check_flags():
    """Flags and the output location, before anything is read."""
    from dfmjax import preflight
    from dfmjax.errors import DfmError

    if not FLAGS.data_root:
        raise DfmError("--data_root is required")
    preflight.check_int("--k", FLAGS.k, 1, why="eigenpairs per shape")
    preflight.check_int("--workers", FLAGS.workers, 1)
    if FLAGS.perturb_out:
        from dfmjax.perturb import KINDS

        bad = [v for v in FLAGS.perturb_levels if not (v.strip().isdigit() and 1 <= int(v) <= 5)]
        if bad or not FLAGS.perturb_levels:
            raise preflight.problem("bad flag value", "--perturb_levels",
                                    f"{','.join(bad) or '(empty)'}: levels are integers in 1..5")
        unknown = [k for k in FLAGS.perturb_kinds or () if k not in KINDS]
        if unknown:
            raise preflight.problem("bad flag value", "--perturb_kinds",
                                    f"unknown kind(s) {', '.join(unknown)}: expected some of {', '.join(KINDS)}")
        if os.path.abspath(FLAGS.perturb_out) == os.path.abspath(FLAGS.data_root):
            raise preflight.problem("bad flag value", "--perturb_out", "the perturbed copy cannot overwrite --data_root")
        preflight.check_output_dir(FLAGS.perturb_out, "--perturb_out")


def check_dataset(ds, k):
    """Every mesh valid and large enough for k eigenpairs, the geodesics' split readable."""
    from dfmjax import preflight

    for n in ds.names:  # validate every mesh first: one clear error, nothing half-done
        ds.mesh(n)
    preflight.check_vertex_counts([(ds.mesh_path(n), ds.mesh(n).n_vertices) for n in ds.names], k, f"--k {k}",
                                  hint="use a smaller --k")
    return ds.split(FLAGS.geodesics) if FLAGS.geodesics != "none" else []


def main(argv):
    from dfmjax import cache
    from dfmjax.datasets import ShapeDataset
    from dfmjax.parallel import map_with_progress

    cli.start(argv, FLAGS.cache_dir)
    check_flags()
    ds = ShapeDataset(FLAGS.data_root)
    if FLAGS.perturb_out:
        from dfmjax.perturb_dataset import write_perturbed_dataset

        check_dataset(ds, FLAGS.k)
        root = write_perturbed_dataset(FLAGS.data_root, FLAGS.perturb_out, kinds=FLAGS.perturb_kinds or None,
                                       levels=[int(v) for v in FLAGS.perturb_levels], seed=FLAGS.perturb_seed)
        print(f"perturbed copy: {root} (train.txt: the source's training shapes and their levels 1-3)")
        ds = ShapeDataset(root)
    geo_names = check_dataset(ds, FLAGS.k)
    t0 = time.time()
    cd = cache.cache_dir()
    map_with_progress(_basis_job, [(ds.root, n, FLAGS.k, cd) for n in ds.names], desc=f"eigenbases k={FLAGS.k}",
                      workers=FLAGS.workers)
    t1 = time.time()
    print(f"bases: {len(ds.names)} shapes in {t1 - t0:.1f} s ({60 * len(ds.names) / max(t1 - t0, 1e-9):.0f} shapes/min)")
    if geo_names:
        map_with_progress(_geodesic_job, [(ds.root, n, FLAGS.landmark_rows, cd) for n in geo_names], desc="geodesics",
                          workers=FLAGS.workers)
        print(f"geodesics: {len(geo_names)} shapes in {time.time() - t1:.1f} s")
    print(f"cache: {cd}")


if __name__ == "__main__":
    cli.run(main)
