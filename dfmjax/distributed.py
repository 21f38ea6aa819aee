"""Scaling out with JAX's own machinery: a device mesh, ``NamedSharding`` and ``jax.distributed``.

Data-parallel training
    :func:`data_mesh` is a 1-D :class:`jax.sharding.Mesh` with axis ``"data"``
    over all devices (of every process). The batch of pairs is sharded over it
    (``NamedSharding(mesh, P("data"))``: leading axis split, so each device holds
    ``batch_pairs / n_devices`` pairs), parameters and optimizer state are
    replicated (``P()``), and the training step that :mod:`dfmjax.train` hands over is
    ``jax.jit``-compiled with these in/out shardings
    (:func:`make_sharded_train_step`; the training bank is replicated and only the
    step's pair indices are sharded): the step's math is unchanged and XLA's SPMD
    partitioner inserts the all-reduce of the gradients (the batch mean of the
    loss spans the sharded axis). The global batch stays ``cfg.batch_pairs``, so
    a run on N devices follows the single-device run up to float reassociation.

Several processes (hosts)
    :func:`initialize` wraps ``jax.distributed.initialize(coordinator_address,
    num_processes, process_id)`` (on CPU with gloo collectives). Every process
    draws the same pairs for a step (they derive from ``(seed, step)``), feeds
    only its own rows of the batch (:func:`process_rows`, :func:`shard_batch`,
    built with ``jax.make_array_from_process_local_data``), and the global arrays
    are stitched together by JAX. Checkpoints hold host (numpy) copies of the
    replicated state, written by orbax with all processes taking part (orbax's
    primary process writes replicated data), so that a checkpoint restores on
    any device topology, one device included (the I/O is :mod:`dfmjax.checkpoint`'s).

Sharded evaluation
    :func:`owner_of_targets` splits the pairs of an evaluation over processes by
    target shape (each process then computes the geodesics of its own targets
    only), :func:`map_over_devices` spreads per-pair matching over the local
    devices (one thread per device, ``jax.default_device``), and
    :func:`gather_objects` collects the per-process results (pickled, through
    ``jax.experimental.multihost_utils.process_allgather``) so that
    :func:`dfmjax.evaluation.evaluate` assembles them in the single-device
    order: the output is identical to the single-device one.
"""

from __future__ import annotations

import os
import pickle
import threading
from typing import Any, Callable, Dict, List, Optional, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from dfmjax.errors import DfmError

__all__ = [
    "DATA_AXIS",
    "initialize",
    "is_multiprocess",
    "is_primary",
    "data_mesh",
    "batch_sharding",
    "replicated_sharding",
    "resolve_data_parallel",
    "cpu_thread_pool_size",
    "simulated_cpu_env",
    "process_rows",
    "replicate",
    "shard_batch",
    "to_host",
    "make_sharded_train_step",
    "gather_objects",
    "owner_of_targets",
    "map_over_devices",
]

DATA_AXIS = "data"


# ---------------------------------------------------------------------------------------
# Processes
# ---------------------------------------------------------------------------------------
def initialize(
    coordinator_address: Optional[str] = None,
    num_processes: Optional[int] = None,
    process_id: Optional[int] = None,
    local_device_ids: Optional[Sequence[int]] = None,
    cpu_collectives: str = "gloo",
) -> bool:
    """Join a multi-process JAX run; call it before anything else touches JAX.

    Args:
      coordinator_address: ``host:port`` of process 0's coordinator service (the same
        string on every process).
      num_processes: total number of processes.
      process_id: this process's rank, ``0 <= process_id < num_processes``.
      local_device_ids: the local devices this process drives (default: all of them).
      cpu_collectives: cross-process collectives of the CPU backend (``"gloo"``; ignored
        by accelerator backends, which use their own, e.g. NCCL).

    Returns:
      ``True`` when ``jax.distributed`` was initialised, ``False`` for a single process
      (``num_processes`` in ``(None, 1)``, nothing to do).
    """
    if num_processes is None or int(num_processes) <= 1:
        if coordinator_address:
            raise DfmError("--coordinator_address given but --num_processes is not > 1")
        return False
    if not coordinator_address:
        raise DfmError("a multi-process run needs --coordinator_address host:port (process 0's address)")
    if process_id is None or not 0 <= int(process_id) < int(num_processes):
        raise DfmError(f"--process_id must be in 0..{int(num_processes) - 1} (got {process_id})")
    if cpu_collectives:
        jax.config.update("jax_cpu_collectives_implementation", cpu_collectives)
    jax.distributed.initialize(
        coordinator_address=coordinator_address,
        num_processes=int(num_processes),
        process_id=int(process_id),
        local_device_ids=None if local_device_ids is None else list(local_device_ids),
    )
    return True


def is_multiprocess() -> bool:
    return jax.process_count() > 1


def is_primary() -> bool:
    """Process 0: the one that logs and writes outputs."""
    return jax.process_index() == 0


# ---------------------------------------------------------------------------------------
# Mesh and shardings
# ---------------------------------------------------------------------------------------
def data_mesh(n_devices: Optional[int] = None) -> Mesh:
    """A 1-D mesh with axis ``"data"`` over the first ``n_devices`` of ``jax.devices()``
    (default all; ``jax.devices()`` lists the devices of every process)."""
    devs = jax.devices()
    n = len(devs) if n_devices is None else int(n_devices)
    if not 1 <= n <= len(devs):
        raise DfmError(f"data_mesh: asked for {n} devices, {len(devs)} exist")
    return Mesh(np.array(devs[:n]), (DATA_AXIS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over ``"data"``, other axes whole."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicated_sharding(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh."""
    return NamedSharding(mesh, P())


def resolve_data_parallel(flag: Optional[bool], batch: int) -> Optional[Mesh]:
    """The mesh a training run uses, or ``None`` for the plain single-device step.

    ``flag=None`` (the default): data-parallel whenever several devices exist. In one
    process the mesh spans the largest number of devices that divides ``batch`` (the
    global batch never changes); several processes must divide it exactly.
    """
    n_dev = jax.device_count()
    if flag is None:
        flag = n_dev > 1
    if not flag:
        if is_multiprocess():
            raise DfmError("a multi-process run must be data-parallel (--data_parallel)")
        return None
    if batch % n_dev == 0:
        mesh = data_mesh(n_dev)
    elif is_multiprocess():
        raise DfmError(
            f"batch_pairs={batch} is not divisible by the {n_dev} devices of the {jax.process_count()} processes; "
            "set --batch_pairs to a multiple of the device count"
        )
    else:
        n = max(d for d in range(1, n_dev + 1) if batch % d == 0)
        mesh = data_mesh(n)
    n_local = sum(d.process_index == jax.process_index() for d in mesh.devices.flat)
    if mesh.devices.flat[0].platform == "cpu" and n_local > 1 and cpu_thread_pool_size() < 2 * n_local:
        import warnings

        warnings.warn(
            f"{n_local} CPU devices share a thread pool of {cpu_thread_pool_size()} threads: the training step's "
            "collectives may deadlock; start the process with NPROC set to at least 4 x the device count "
            "(dfmjax.distributed.simulated_cpu_env)", RuntimeWarning, stacklevel=2)
    return mesh


def cpu_thread_pool_size() -> int:
    """The size of XLA's CPU thread pool: ``$NPROC`` if set (read once, when JAX starts
    its CPU backend), else the number of usable cores."""
    try:
        return max(int(os.environ["NPROC"]), 1)
    except (KeyError, ValueError):
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def simulated_cpu_env(n_devices: int, env: Optional[Dict[str, str]] = None) -> Dict[str, str]:
    """Environment for a *new* process that simulates ``n_devices`` CPU devices.

    Sets ``XLA_FLAGS=--xla_force_host_platform_device_count=n`` (keeping other XLA flags)
    and ``JAX_PLATFORMS=cpu``, and raises ``NPROC`` (XLA's CPU thread-pool size) to at least
    ``4 * n``: the simulated devices share that pool and a collective blocks a thread until
    every device reaches it, so with as few threads as cores (2 here) a step with
    concurrent collectives deadlocks (seen with the training step on this machine).
    """
    env = dict(os.environ if env is None else env)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count")]
    env["XLA_FLAGS"] = " ".join(flags + [f"--xla_force_host_platform_device_count={int(n_devices)}"])
    env["JAX_PLATFORMS"] = "cpu"
    env["NPROC"] = str(max(4 * int(n_devices), cpu_thread_pool_size()))
    return env


def process_rows(batch: int, mesh: Mesh) -> slice:
    """The rows of a ``(batch, ...)`` global batch that this process feeds (contiguous)."""
    if batch % mesh.size:
        raise DfmError(f"batch of {batch} pairs is not divisible by the mesh's {mesh.size} devices")
    idx = batch_sharding(mesh).addressable_devices_indices_map((batch,))
    rows = sorted({i for s in idx.values() for i in range(*s[0].indices(batch))})
    if not rows or rows != list(range(rows[0], rows[-1] + 1)):
        raise DfmError(f"process {jax.process_index()} holds non-contiguous batch rows {rows}")
    return slice(rows[0], rows[-1] + 1)


def replicate(tree, mesh: Mesh):
    """Global replicated arrays from host values that are the same on every process."""
    sh = replicated_sharding(mesh)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sh, lambda index: x[index])

    return jax.tree_util.tree_map(put, to_host(tree))


def shard_batch(local_tree, mesh: Mesh, batch: int):
    """Global ``(batch, ...)`` arrays sharded over ``"data"`` from this process's rows
    (``local_tree`` leaves are ``(len(process_rows(batch, mesh)), ...)`` host arrays)."""
    sh = batch_sharding(mesh)

    def put(x):
        x = np.asarray(x)
        return jax.make_array_from_process_local_data(sh, x, (batch,) + x.shape[1:])

    return jax.tree_util.tree_map(put, local_tree)


def to_host(tree):
    """numpy copies of (fully replicated or addressable) arrays; other leaves unchanged."""

    def get(x):
        if isinstance(x, jax.Array):
            if not x.is_fully_addressable and not x.is_fully_replicated:
                raise DfmError("to_host: array is split over processes")
            return np.asarray(x.addressable_shards[0].data) if not x.is_fully_addressable else np.asarray(x)
        return x

    return jax.tree_util.tree_map(get, tree)


# ---------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------
def make_sharded_train_step(step_fn: Callable, mesh: Mesh, n_args: int = 5, batch_args: Sequence[int] = (3,),
                            n_out: int = 4) -> Callable:
    """``step_fn`` jit-compiled for ``mesh``: the arguments at ``batch_args`` sharded on their
    leading (batch) axis over ``"data"``, the other ``n_args`` arguments and the ``n_out``
    outputs replicated.

    For the training step of :func:`dfmjax.train_step.bank_step_fn`
    (``(params, opt_state, bank, idx, key) -> (params, opt_state, loss, finite)``) only the
    ``(B, 2)`` pair indices are sharded (the defaults); the replicated bank is gathered
    inside the step, so each device holds ``B / n_devices`` pairs and XLA inserts the
    gradient all-reduce. Pass global arrays (:func:`replicate`, :func:`shard_batch`).
    """
    rep, bat = replicated_sharding(mesh), batch_sharding(mesh)
    batch_args = set(int(i) for i in batch_args)
    return jax.jit(
        step_fn,
        in_shardings=tuple(bat if i in batch_args else rep for i in range(n_args)),
        out_shardings=tuple(rep for _ in range(n_out)),
    )


# ---------------------------------------------------------------------------------------
# Evaluation
# ---------------------------------------------------------------------------------------
def gather_objects(obj: Any) -> List[Any]:
    """``[obj of process 0, obj of process 1, ...]`` on every process (picklable objects).

    One process: ``[obj]``. Several: pickled, padded to a common length and exchanged with
    ``process_allgather`` (bytes travel as uint8, so floats come back bit-exact).
    """
    if not is_multiprocess():
        return [obj]
    from jax.experimental import multihost_utils as mhu

    data = np.frombuffer(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL), np.uint8)
    lens = np.asarray(mhu.process_allgather(np.array([len(data)], np.int32))).reshape(-1)
    buf = np.zeros(int(lens.max()), np.uint8)
    buf[: len(data)] = data
    allb = np.asarray(mhu.process_allgather(buf))
    return [pickle.loads(allb[i, : int(n)].tobytes()) for i, n in enumerate(lens)]


def owner_of_targets(names: Sequence[str], n_parts: int) -> Dict[str, int]:
    """Shape name -> part that scores every pair with that target (sorted names, round robin)."""
    return {n: i % int(n_parts) for i, n in enumerate(sorted(names))}


def map_over_devices(fn: Callable[[Any], Any], items: Sequence[Any], devices: Optional[Sequence] = None) -> List[Any]:
    """``[fn(x) for x in items]``, item ``i`` computed with ``jax.default_device(devices[i % D])``.

    One thread per device runs its items in order, so the devices work concurrently
    (XLA releases the GIL); inputs that are not committed to a device follow the default
    device. ``devices`` default: this process's local devices. The first exception is
    re-raised.
    """
    items = list(items)
    devices = list(jax.local_devices() if devices is None else devices)
    if len(devices) <= 1 or len(items) <= 1:
        if devices:
            with jax.default_device(devices[0]):
                return [fn(x) for x in items]
        return [fn(x) for x in items]
    out: List[Any] = [None] * len(items)
    errors: List[BaseException] = []

    def work(d: int):
        try:
            with jax.default_device(devices[d]):
                for i in range(d, len(items), len(devices)):
                    if errors:
                        return
                    out[i] = fn(items[i])
        except BaseException as e:  # noqa: BLE001 - re-raised in the caller's thread
            errors.append(e)

    threads = [threading.Thread(target=work, args=(d,), daemon=True) for d in range(min(len(devices), len(items)))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    return out
