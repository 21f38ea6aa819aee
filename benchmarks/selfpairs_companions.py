"""Make the 400-pair companions of the reproduce table's rows: each row's model and settings on
FAUST_r's 20 test self-pairs (``tr_reg_080 -> tr_reg_080``, ...), ``<record>.selfpairs.json``.

The 400-pair convention (ULRSSM and its successors) averages the direct maps over the 380 ordered
test pairs and the 20 self-pairs; :func:`dfmjax.reporting.convention_400` adds those columns to a
row whose companion is committed. This script derives each companion's command from the row's
own record (its ``command``; the committed checkpoint's row: its refined record, the first of
:data:`dfmjax.reporting.LEARNED_RECORD_FILES`), with ``--pairs test_self`` and the companion's ``--out``, and runs
the ones that are missing, one after the other:

  python benchmarks/selfpairs_companions.py             # run every missing companion
  python benchmarks/selfpairs_companions.py --dry_run   # print the commands only
  python benchmarks/reproduce.py --from_committed       # then re-render the table

Records written before a flag was renamed or a default changed are translated so that the
companion has the row's settings: ``--zoomout_step`` is ``--refine_step``; a record without
``--refinement`` was refined from the paper's ZoomOut (the default then) and had no axiomatic
candidate, so ``--refinement paper --candidates none`` are added. Every companion's command is
kept in its own record.
"""

from __future__ import annotations

import json
import os
import shlex
import subprocess
import sys

from absl import app, flags

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
sys.path.insert(0, ROOT)

from dfmjax.reporting import LEARNED_RECORD_FILES  # noqa: E402
from dfmjax.rerender import self_pairs_file  # noqa: E402
from reproduce_rows import EXTRA_LEARNED  # noqa: E402

RESULTS = os.path.join(HERE, "results")
RENAMED = {"--zoomout_step": "--refine_step"}

flags.DEFINE_bool("dry_run", False, "Print the commands, run nothing.")
FLAGS = flags.FLAGS


def _set(tokens, flag, value):
    """``tokens`` with ``flag value`` set (replaced where present, appended where not)."""
    out, i, done = [], 0, False
    while i < len(tokens):
        t = tokens[i]
        if t == flag or t.startswith(flag + "="):
            out += [flag, value]
            i += 1 if "=" in t else 2
            done = True
            continue
        out.append(t)
        i += 1
    return out if done else out + [flag, value]


def _renamed(token: str) -> str:
    """A command-line token with an old flag name replaced by today's (``--flag`` or ``--flag=value``)."""
    flag, eq, value = token.partition("=")
    return RENAMED.get(flag, flag) + eq + value


def companion_command(record_command: str, companion_path: str) -> list:
    """The evaluation command of a record's self-pair companion (argv, from the repository root)."""
    tokens = [_renamed(t) for t in shlex.split(record_command)]
    if tokens and tokens[0] == "python":
        tokens = tokens[1:]
    if not tokens or not tokens[0].endswith("evaluate.py"):
        raise ValueError(f"not an experiments/evaluate.py command: {record_command!r}")
    names = {t.partition("=")[0] for t in tokens}
    if "--refinement" not in names:
        tokens += ["--refinement", "paper"]
        if "--candidates" not in names:
            tokens += ["--candidates", "none"]
    tokens = _set(_set(tokens, "--pairs", "test_self"), "--out", os.path.relpath(companion_path, ROOT))
    if "--noprogress" not in tokens:
        tokens.append("--noprogress")
    return [sys.executable] + tokens


def main(argv):
    del argv
    todo = []
    for record in list(LEARNED_RECORD_FILES[:1]) + [f for _, f in EXTRA_LEARNED]:
        path = os.path.join(RESULTS, record)
        companion = os.path.join(RESULTS, self_pairs_file(record))
        if not os.path.isfile(path) or os.path.isfile(companion):
            continue
        with open(path) as f:
            todo.append((record, companion_command(json.load(f)["command"], companion)))
    print(f"{len(todo)} companion(s) missing", file=sys.stderr)
    for record, cmd in todo:
        print(" ".join(shlex.quote(c) for c in cmd), flush=True)
        if not FLAGS.dry_run:
            subprocess.run(cmd, cwd=ROOT, check=True)


if __name__ == "__main__":
    app.run(main)
