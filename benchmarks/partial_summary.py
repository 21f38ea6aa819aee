"""Means of the per-pair records an interrupted evaluation left in ``<out>.partial/``.

    python benchmarks/partial_summary.py benchmarks/results/generalisation/unsup/faust_test.json.partial

Prints, per stage and kind, the mean error (x100) and how many pairs / shapes it averages.
An unfinished set is reported as such (never as a result); the evaluation's own command
resumes it from these records.
"""

import glob
import sys
from collections import defaultdict

import numpy as np


def main(folder):
    acc = defaultdict(list)
    for f in sorted(glob.glob(f"{folder}/*.npz")):
        with np.load(f, allow_pickle=True) as z:
            for k in z.files:
                if k.endswith(".err"):
                    acc[k[:-4]].append(100 * float(np.mean(z[k])))
    for k, v in sorted(acc.items()):
        print(f"{k:28s} {np.mean(v):7.2f}  ({len(v)} records)")


if __name__ == "__main__":
    main(sys.argv[1])
