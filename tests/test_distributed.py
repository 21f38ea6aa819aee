"""Data-parallel training and sharded evaluation (dfmjax.distributed).

JAX fixes its devices when it starts and this test process already runs it on one
CPU device, so the multi-device scenarios run in subprocesses (tests/_dist_worker.py):

* ``sim``: one process with 2 simulated CPU devices
  (``XLA_FLAGS=--xla_force_host_platform_device_count=2``) trains the same tiny run
  single-device and data-parallel, and evaluates unsharded and over both devices;
* ``mp``: two real processes joined by ``jax.distributed.initialize`` on 127.0.0.1
  (gloo CPU collectives, one device each) train data-parallel and evaluate with the
  pairs split over the processes.

Tolerance of the training comparison (float reassociation only): the gradient
all-reduce sums per-device partial sums, so the loss agrees to 1e-5 (relative) and
every parameter whose gradient is not rounding noise to 1e-6 (absolute; measured
~3e-8 after 3 steps). Entries whose gradient is zero in exact arithmetic (the
diagonal of DiffusionNet's ``grad_im`` kernels: RMS gradient ~1e-9, vs ~5e-3
elsewhere) get Adam steps of +-lr from the sign of that noise in BOTH runs; they
are only bounded by 2 * lr * steps. Evaluation is compared exactly (same floats,
same order, same saved maps).
"""

import json
import os
import pickle
import socket
import subprocess
import sys

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WORKER = os.path.join(REPO, "tests", "_dist_worker.py")
STEPS = 3
LR = 1e-3  # tests/_dist_worker.py tiny_config


def _env(cache: str, n_devices: int = 0) -> dict:
    from dfmjax.distributed import simulated_cpu_env

    env = dict(os.environ)
    if n_devices:
        env = simulated_cpu_env(n_devices, env)
    else:
        flags = [f for f in env.get("XLA_FLAGS", "").split() if "force_host_platform_device_count" not in f]
        env["XLA_FLAGS"] = " ".join(flags)
        env["JAX_PLATFORMS"] = "cpu"
    env["DFMJAX_CACHE"] = cache
    env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _fail(what: str, logs) -> None:
    tail = "\n".join(l for l in logs.splitlines() if not l.startswith(("W0", "I0")))[-4000:]
    pytest.fail(f"{what}\n{tail}")


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    from dfmjax.synthetic import write_family

    base = tmp_path_factory.mktemp("dist")
    root = write_family(str(base / "family"), n_train=4, n_test=2, seed=0, n_subdiv=1)
    return {"root": root, "cache": str(base / "cache"), "out": str(base / "out")}


@pytest.fixture(scope="module")
def sim_run(family):
    os.makedirs(family["out"], exist_ok=True)
    cmd = [sys.executable, WORKER, "sim", "--family", family["root"], "--out", family["out"], "--steps", str(STEPS)]
    try:
        p = subprocess.run(cmd, env=_env(family["cache"], 2), capture_output=True, text=True, timeout=240)
    except subprocess.TimeoutExpired as e:
        _fail("sim worker timed out", (e.stderr or b"").decode() if isinstance(e.stderr, bytes) else (e.stderr or ""))
    if p.returncode != 0:
        _fail(f"sim worker failed ({p.returncode})", p.stderr)
    return family["out"]


@pytest.fixture(scope="module")
def mp_run(family, sim_run):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = _env(family["cache"])
    procs = [
        subprocess.Popen([sys.executable, WORKER, "mp", "--family", family["root"], "--out", family["out"],
                          "--steps", str(STEPS), "--port", str(port), "--process_id", str(i), "--num_processes", "2"],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for i in range(2)
    ]
    logs = []
    try:
        for p in procs:
            logs.append(p.communicate(timeout=240)[0])
    except subprocess.TimeoutExpired:
        for p in procs:
            p.kill()
        _fail("two-process run timed out", "\n".join(p.communicate()[0] for p in procs))
    for i, p in enumerate(procs):
        if p.returncode != 0:
            _fail(f"process {i} failed ({p.returncode})", "\n".join(logs))
    return family["out"], logs


def _load(out: str, name: str) -> dict:
    with np.load(os.path.join(out, name)) as z:
        return {k: z[k] for k in z.files}


def _signal_mask(out: str) -> dict:
    """Parameter entries whose RMS gradient (Adam's nu, single-device run) is above rounding noise."""
    import jax
    import orbax.checkpoint as ocp

    from dfmjax.train import _manager

    mngr = _manager(os.path.join(out, "run_single"))
    st = mngr.restore(mngr.latest_step(), args=ocp.args.StandardRestore())["opt_state"]
    nu = st[0]["nu"]
    leaves = jax.tree_util.tree_flatten_with_path(nu)[0]
    return {jax.tree_util.keystr(k): np.sqrt(np.asarray(v)) > 1e-6 for k, v in leaves}


def _assert_params_match(single: dict, other: dict, mask: dict) -> None:
    assert sorted(single) == sorted(other) == sorted(mask)
    n_noise = 0
    for k in single:
        a, b, m = single[k], other[k], mask[k]
        np.testing.assert_allclose(b[m], a[m], rtol=0, atol=1e-6, err_msg=k)
        assert np.all(np.abs(b - a) <= 2 * LR * STEPS + 1e-6), k
        n_noise += int((~m).sum())
    total = sum(v.size for v in single.values())
    assert n_noise <= 0.02 * total, f"{n_noise} of {total} entries have a noise-level gradient"


def _history(out: str, run: str):
    with open(os.path.join(out, run, "history.jsonl")) as f:
        return [json.loads(l) for l in f]


def _assert_same_eval(ref: dict, other: dict) -> None:
    ref, other = dict(ref), dict(other)
    lm_r, lm_o = ref.pop("_landmark_errors"), other.pop("_landmark_errors")
    assert ref == other  # every float exactly, in the same order
    assert lm_r.keys() == lm_o.keys()
    for s in lm_r:
        for k in lm_r[s]:
            assert np.array_equal(lm_r[s][k], lm_o[s][k]), (s, k)
    assert ref["n_pairs"] == 4 and len(ref["zoomout"]["per_pair"]) == 4 and len(ref["raw"]["per_shape"]) == 4
    assert np.isfinite(ref["zoomout"]["direct"]) and ref["zoomout"]["direct"] > 0


def _read_dir(d: str) -> dict:
    out = {}
    for root, _, files in os.walk(d):
        for f in files:
            with open(os.path.join(root, f)) as fh:
                out[os.path.relpath(os.path.join(root, f), d)] = fh.read()
    return out


# ----------------------------------------------------------------------------- one process, 2 devices
def test_sharded_training_matches_single_device(sim_run):
    with open(os.path.join(sim_run, "losses.json")) as f:
        logs = json.load(f)["logs"]
    assert any("over 2 devices" in l for l in logs["dp"]), logs["dp"][:2]
    assert any(l.startswith("resumed from step 1") for l in logs["dp"])  # the sharded run was stopped and resumed
    assert not any("data-parallel" in l for l in logs["single"])
    h1, h2 = _history(sim_run, "run_single"), _history(sim_run, "run_dp")
    assert [h["step"] for h in h1] == [h["step"] for h in h2] == list(range(1, STEPS + 1))
    np.testing.assert_allclose([h["loss"] for h in h2], [h["loss"] for h in h1], rtol=1e-5)
    single, dp = _load(sim_run, "params_single.npz"), _load(sim_run, "params_dp.npz")
    _assert_params_match(single, dp, _signal_mask(sim_run))


def test_data_parallel_checkpoint_restores_on_one_device(sim_run):
    """Checkpoints of a mesh run hold host copies: they load on this 1-device process."""
    import jax

    from dfmjax.train import load_params

    cfg, params, step = load_params(os.path.join(sim_run, "run_dp"))
    assert step == STEPS and cfg.batch_pairs == 4
    leaves = jax.tree_util.tree_flatten_with_path(params)[0]
    dp = _load(sim_run, "params_dp.npz")
    assert len(leaves) == len(dp)
    for k, v in leaves:
        assert np.array_equal(np.asarray(v), dp[jax.tree_util.keystr(k)])


def test_sharded_evaluation_equals_unsharded(sim_run):
    with open(os.path.join(sim_run, "eval_single.pkl"), "rb") as f:
        ref = pickle.load(f)
    with open(os.path.join(sim_run, "eval_dp.pkl"), "rb") as f:
        dev = pickle.load(f)
    _assert_same_eval(ref, dev)


# ----------------------------------------------------------------------------- two real processes
def test_two_processes_train_like_one(mp_run):
    out, logs = mp_run
    assert "over 2 devices (2 process(es))" in logs[0] and "pairs 0..1" in logs[0], logs[0][-2000:]
    assert "data-parallel" not in logs[1]  # process 1 does not log
    h1, hm = _history(out, "run_single"), _history(out, "run_mp")
    assert [h["step"] for h in hm] == list(range(1, STEPS + 1))  # written once, by process 0
    np.testing.assert_allclose([h["loss"] for h in hm], [h["loss"] for h in h1], rtol=1e-5)
    _assert_params_match(_load(out, "params_single.npz"), _load(out, "params_mp.npz"), _signal_mask(out))


def test_two_processes_evaluate_like_one(mp_run):
    out, _ = mp_run
    with open(os.path.join(out, "eval_single.pkl"), "rb") as f:
        ref = pickle.load(f)
    with open(os.path.join(out, "eval_mp.pkl"), "rb") as f:
        mp = pickle.load(f)
    _assert_same_eval(ref, mp)
    ref_maps, mp_maps = _read_dir(os.path.join(out, "maps_single")), _read_dir(os.path.join(out, "maps_mp"))
    assert len(ref_maps) == 2 * (2 * 4 + 4)  # raw/ and refined: 2 maps per pair, 1 per shape
    assert mp_maps == ref_maps


# ----------------------------------------------------------------------------- in-process helpers
def test_helpers_on_one_device():
    import jax

    from dfmjax import distributed as dist
    from dfmjax.errors import DfmError

    assert dist.resolve_data_parallel(None, 4) is None  # one device: the plain step
    assert dist.resolve_data_parallel(False, 4) is None
    mesh = dist.data_mesh()
    assert mesh.axis_names == ("data",) and mesh.size == jax.device_count()
    assert dist.process_rows(4, mesh) == slice(0, 4)
    with pytest.raises(DfmError):
        dist.data_mesh(jax.device_count() + 1)
    assert dist.gather_objects({"a": 1}) == [{"a": 1}]
    own = dist.owner_of_targets(["c", "a", "b", "d", "e"], 2)
    assert own == {"a": 0, "b": 1, "c": 0, "d": 1, "e": 0}
    # map_over_devices keeps the order and re-raises
    assert dist.map_over_devices(lambda x: x * x, range(5), [jax.devices()[0]] * 2) == [0, 1, 4, 9, 16]
    with pytest.raises(ZeroDivisionError):
        dist.map_over_devices(lambda x: 1 // (x - 3), range(5), [jax.devices()[0]] * 2)
    # a multi-process start needs its coordinates
    with pytest.raises(DfmError):
        dist.initialize(None, 2, 0)
    with pytest.raises(DfmError):
        dist.initialize("127.0.0.1:1", 2, 5)
    assert dist.initialize(None, None, None) is False
    env = dist.simulated_cpu_env(4, {"XLA_FLAGS": "--xla_foo --xla_force_host_platform_device_count=9"})
    assert env["XLA_FLAGS"] == "--xla_foo --xla_force_host_platform_device_count=4" and int(env["NPROC"]) >= 16
    # replicate / shard_batch / to_host round trip on a 1-device mesh
    tree = {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}
    assert np.array_equal(dist.to_host(dist.replicate(tree, mesh))["w"], tree["w"])
    batch = np.arange(8, dtype=np.float32).reshape(4, 2)
    g = dist.shard_batch({"x": batch}, mesh, 4)["x"]
    assert g.shape == (4, 2) and np.array_equal(np.asarray(g), batch)


def test_batch_rows_are_a_slice_of_the_global_batch():
    from dfmjax.batching import ShapeBank
    from dfmjax.model import ModelConfig
    from dfmjax.train import TrainConfig, batch_for_step

    rng = np.random.default_rng(0)
    bank = ShapeBank([f"s{i}" for i in range(5)], {"x": rng.normal(size=(5, 7, 3)).astype(np.float32)}, {"x": 7},
                     rng.normal(size=(5, 4, 6)).astype(np.float32), rng.normal(size=(5, 4, 6)).astype(np.float32))
    cfg = TrainConfig(model=ModelConfig(), batch_pairs=4, seed=1)
    full = batch_for_step(bank, cfg, 7)
    part = batch_for_step(bank, cfg, 7, rows=slice(2, 4))
    assert np.array_equal(part[0]["x"], full[0]["x"][2:4]) and np.array_equal(part[1]["x"], full[1]["x"][2:4])
    for a, b in zip(part[2], full[2]):
        assert np.array_equal(a, b[2:4])
