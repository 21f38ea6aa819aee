"""Start-up cost of a process: ``import ml_dtypes`` and ``import jax`` under one or more interpreters.

Why ``pyproject.toml`` holds ``ml_dtypes`` below 0.7: every command and every script the tests start
pays these imports. Each interpreter runs each import ``--repeats`` times as a fresh
``python -c`` (the time includes the interpreter's own start-up, measured apart as
``python -c pass``); the median is reported. Give a second interpreter, e.g. a virtual environment
with ``--system-site-packages`` and another ``ml_dtypes``, to compare versions in the same run:

    python -m venv --system-site-packages /tmp/ml7 && /tmp/ml7/bin/pip install ml_dtypes==0.7.0
    python benchmarks/bench_startup.py --python /tmp/ml7/bin/python

Writes ``benchmarks/results/startup.json``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from _common import run_info, write_result  # noqa: E402

SNIPPETS = {"python": "pass", "ml_dtypes": "import ml_dtypes", "jax": "import jax"}


def _seconds(python: str, code: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([python, "-c", code], check=True, capture_output=True)
    return time.perf_counter() - t0


def measure(python: str, repeats: int) -> dict:
    version = subprocess.run([python, "-c", "import ml_dtypes; print(ml_dtypes.__version__)"], check=True,
                             capture_output=True, text=True).stdout.strip()
    row = {"python": python, "ml_dtypes": version}
    for name, code in SNIPPETS.items():
        row[f"{name}_s"] = statistics.median(_seconds(python, code) for _ in range(repeats))
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--python", action="append", default=[], help="another interpreter to time (repeatable)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "startup.json"))
    a = ap.parse_args()
    if a.repeats < 1:
        raise SystemExit(f"error: bad flag value (--repeats): {a.repeats} must be >= 1")
    for p in a.python:
        if not os.path.isfile(p):
            raise SystemExit(f"error: --python {p}: no such interpreter")
    rows = [measure(p, a.repeats) for p in [sys.executable] + a.python]
    for r in rows:
        print(f"ml_dtypes {r['ml_dtypes']:8s} python {r['python_s']:.2f} s  import ml_dtypes {r['ml_dtypes_s']:.2f} s  "
              f"import jax {r['jax_s']:.2f} s  ({r['python']})")
    write_result(a.out, dict(run_info(), benchmark="startup", repeats=a.repeats, rows=rows))


if __name__ == "__main__":
    main()
