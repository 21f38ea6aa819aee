"""Training steps/s through ``experiments/train.py``: this tree against an earlier commit, same run.

    python benchmarks/bench_train_speed.py --baseline 7d1ec78 --steps 12

For each preset (``diffusionnet_cpu``: configs/faust_cpu.py; ``kpconv_cpu``: the same with
``--backbone kpconv``; ``kpconv_paper``: configs/faust_paper.py) both trees run the SAME
command -- ``train.py --config C --data_root D --stop_at N --log_every 1 --val_every 0`` on the
same 8 FAUST_r training shapes (``experiments/make_subset.py``; the pairs and the
augmentation of every step derive from the seed, so both sides do the same work) -- one
after the other, alternating baseline / current per preset, so that the machine's load
hits both alike. The baseline tree is a ``git worktree`` of ``--baseline`` (its own code,
imported through its own ``experiments/``). Steps/s are read off ``history.jsonl`` (one
record a step), skipping the first ``--warmup`` steps (compilation). Pre-processing is
cached (one cache per tree) and not timed.

Writes ``benchmarks/results/train_speed.json`` with ``speedup_vs_previous`` per preset.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

PRESETS = {
    "diffusionnet_cpu": ["--config", "experiments/configs/faust_cpu.py"],
    "kpconv_cpu": ["--config", "experiments/configs/faust_cpu.py", "--backbone", "kpconv"],
    "kpconv_paper": ["--config", "experiments/configs/faust_paper.py"],
}


def steps_per_s(history: str, warmup: int) -> float:
    recs = [json.loads(line) for line in open(history) if '"loss"' in line]
    t = [r["time"] for r in recs if r["step"] > warmup]
    return (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else float("nan")


def run(tree: str, args, workdir: str, cache: str, stop_at: int, timeout: int):
    env = dict(os.environ, DFMJAX_CACHE=cache)
    env.pop("PYTHONPATH", None)
    cmd = [sys.executable, os.path.join(tree, "experiments", "train.py"), *args, "--workdir", workdir,
           "--stop_at", str(stop_at), "--log_every", "1", "--val_every", "0", "--ckpt_every", "100000"]
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{p.stderr[-3000:]}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", default="7d1ec78", help="commit to compare against (before the speed work)")
    ap.add_argument("--data_root", default=os.path.join(REPO, "..", "shared", "data", "FAUST_r"))
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--presets", default=",".join(PRESETS))
    ap.add_argument("--timeout", type=int, default=1800)
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "train_speed.json"))
    a = ap.parse_args()
    from _common import run_info, write_result

    tmp = tempfile.mkdtemp(prefix="bench-train-")
    base_tree = os.path.join(tmp, "baseline")
    subprocess.run(["git", "worktree", "add", "--detach", base_tree, a.baseline], cwd=REPO, check=True,
                   capture_output=True)
    try:
        names = [f"tr_reg_{i:03d}" for i in range(8)]
        subset = os.path.join(tmp, "faust8")
        subprocess.run([sys.executable, "experiments/make_subset.py", "--data_root", a.data_root,
                        "--train", ",".join(names[:6]), "--test", ",".join(names[6:]), "--out", subset],
                       cwd=REPO, check=True, capture_output=True)
        out = {}
        for preset in a.presets.split(","):
            row = {}
            for label, tree in (("previous", base_tree), ("current", REPO)):
                wd = os.path.join(tmp, f"{preset}-{label}")
                cache = os.path.join(tmp, f"cache-{label}")
                run(tree, PRESETS[preset] + ["--data_root", subset], wd, cache, a.steps + a.warmup, a.timeout)
                row[f"{label}_steps_per_s"] = steps_per_s(os.path.join(wd, "history.jsonl"), a.warmup)
                print(f"{preset:18s} {label:9s} {row[f'{label}_steps_per_s']:.3f} steps/s", flush=True)
            row["speedup"] = row["current_steps_per_s"] / row["previous_steps_per_s"]
            out[preset] = row
            # Written after every preset, so a stopped run keeps the presets it finished.
            res = dict(info=run_info(), baseline=a.baseline, steps_timed=a.steps, warmup=a.warmup,
                       data="8 FAUST_r training shapes (tr_reg_000-007)", presets=out,
                       presets_requested=a.presets.split(","),
                       speedup_vs_previous={k: round(v["speedup"], 2) for k, v in out.items()},
                       targets={"diffusionnet_cpu": 2.0, "kpconv_cpu": 5.0, "kpconv_paper": 5.0})
            write_result(a.out, res)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", base_tree], cwd=REPO, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
