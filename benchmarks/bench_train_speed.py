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

``--pool_threads N`` runs both trees with an XLA CPU thread pool of N threads (default: one a
core). On a 2-core machine the baseline 7d1ec78's KPConv step deadlocks in XLA's pool: its two
batched LAPACK SVDs each wait on sub-tasks queued on the 2-thread pool they occupy. The option
preloads ``benchmarks/_pool_threads.c`` (built with ``cc``), which makes ``sched_getaffinity``
report N CPUs, so that XLA sizes its pool to N; the threads still share the real cores. Both
trees run under it alike, and the current tree is also timed without it
(``current_default_pool_steps_per_s``), so the JSON shows what the shim does to the current code.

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


def build_pool_shim(tmp: str) -> str:
    """Compile ``_pool_threads.c`` into ``tmp``; returns the shared library's path."""
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_pool_threads.c")
    lib = os.path.join(tmp, "libpool_threads.so")
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        sys.exit("--pool_threads needs a C compiler (cc or gcc) to build benchmarks/_pool_threads.c")
    p = subprocess.run([cc, "-O2", "-shared", "-fPIC", "-o", lib, src, "-ldl"], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"building {src} failed:\n{p.stderr}")
    return lib


def run(tree: str, args, workdir: str, cache: str, stop_at: int, timeout: int, pool=None):
    """One ``train.py`` run in ``tree``; ``pool``: ``(shim library, threads)`` or None."""
    env = dict(os.environ, DFMJAX_CACHE=cache)
    env.pop("PYTHONPATH", None)
    if pool is not None:
        env.update(LD_PRELOAD=pool[0], DFMJAX_POOL_THREADS=str(pool[1]))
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
    ap.add_argument("--pool_threads", type=int, default=0,
                    help="XLA CPU thread pool size for both trees (0: XLA's default, one a core); see above")
    ap.add_argument("--out", default=os.path.join(REPO, "benchmarks", "results", "train_speed.json"))
    a = ap.parse_args()
    from _common import run_info, write_result

    if a.pool_threads < 0:
        sys.exit(f"--pool_threads must be >= 0, got {a.pool_threads}")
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
        pool = (build_pool_shim(tmp), a.pool_threads) if a.pool_threads else None
        sides = [("previous", base_tree, pool), ("current", REPO, pool)]
        if pool is not None:
            sides.append(("current_default_pool", REPO, None))
        out = {}
        for preset in a.presets.split(","):
            row = {}
            for label, tree, pl in sides:
                wd = os.path.join(tmp, f"{preset}-{label}")
                cache = os.path.join(tmp, f"cache-{'previous' if tree == base_tree else 'current'}")
                try:
                    run(tree, PRESETS[preset] + ["--data_root", subset], wd, cache, a.steps + a.warmup, a.timeout,
                        pl)
                except (RuntimeError, subprocess.TimeoutExpired) as e:  # recorded; the other runs go on
                    row[f"{label}_steps_per_s"] = None
                    row[f"{label}_error"] = str(e).strip().splitlines()[-1][-500:]
                    print(f"{preset:18s} {label:20s} FAILED: {row[f'{label}_error']}", flush=True)
                    continue
                row[f"{label}_steps_per_s"] = steps_per_s(os.path.join(wd, "history.jsonl"), a.warmup)
                print(f"{preset:18s} {label:20s} {row[f'{label}_steps_per_s']:.3f} steps/s", flush=True)
            ok = row["current_steps_per_s"] and row["previous_steps_per_s"]
            row["speedup"] = row["current_steps_per_s"] / row["previous_steps_per_s"] if ok else None
            out[preset] = row
            # Written after every preset, so a stopped run keeps the presets it finished.
            res = dict(info=run_info(), baseline=a.baseline, steps_timed=a.steps, warmup=a.warmup,
                       pool_threads=a.pool_threads or None,
                       data="8 FAUST_r training shapes (tr_reg_000-007)", presets=out,
                       presets_requested=a.presets.split(","),
                       speedup_vs_previous={k: None if v["speedup"] is None else round(v["speedup"], 2)
                                            for k, v in out.items()},
                       targets={"diffusionnet_cpu": 2.0, "kpconv_cpu": 5.0, "kpconv_paper": 5.0})
            write_result(a.out, res)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", base_tree], cwd=REPO, capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
