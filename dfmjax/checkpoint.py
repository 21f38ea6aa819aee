"""All checkpoint and workdir I/O: orbax saves and restores, ``config.json``, validation.

A *workdir* holds ``config.json`` (:meth:`dfmjax.train_config.TrainConfig.to_dict`),
``history.jsonl`` and ``checkpoints/<step>/``: an orbax ``StandardSave`` of
``{"params", "opt_state"}`` (host copies, so that a checkpoint written on any device
topology restores on any other, one device included), committed atomically (orbax writes
a temporary folder and renames it).

:func:`validate_checkpoint` checks a workdir or a ``checkpoints/<step>`` folder before
anything is loaded: the config is readable, the step exists and its commit markers are
complete, every file matches the size and sha256 recorded in ``dfmjax_files.json`` at
save time (read in Python, so a damaged array file is named before orbax opens it; a step
without that record is refused, as its files cannot be checked), the
saved tree is readable and every parameter has the shape that the config's
network initialises. :func:`load_params` validates, restores and checks that the weights
are finite. Every problem is one :class:`~dfmjax.errors.DfmError` of the form
``<what> (<file>): <why>``.
"""

from __future__ import annotations

import functools
import json
import os
import re
import tempfile
import warnings
from typing import Any, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.errors import CheckpointError, DfmError  # CheckpointError re-exported
from dfmjax.pretrained import committed_steps, resolve_checkpoint  # committed_steps re-exported
from dfmjax import cache, distributed as dist
from dfmjax.batching import basis_size, preprocess_mesh, shape_record
from dfmjax.cache import atomic_write_text
from dfmjax.mesh import Mesh
from dfmjax.model import init_params
from dfmjax.train_config import TrainConfig

__all__ = [
    "CheckpointError",
    "manager",
    "save_checkpoint",
    "restore_checkpoint",
    "restore_on_local_device",
    "committed_steps",
    "read_config",
    "write_config",
    "expected_param_shapes",
    "param_shapes",
    "validate_checkpoint",
    "write_file_list",
    "check_file_list",
    "load_params",
]


def _err(what: str, where: str, why: str) -> CheckpointError:
    return CheckpointError(f"{what} ({where}): {why}")


# ---------------------------------------------------------------------------------------
# orbax
# ---------------------------------------------------------------------------------------
def manager(workdir: str, keep: int = 2):
    """The orbax ``CheckpointManager`` of ``<workdir>/checkpoints`` (synchronous saves)."""
    import orbax.checkpoint as ocp

    return ocp.CheckpointManager(
        os.path.join(os.path.abspath(workdir), "checkpoints"),
        options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, enable_async_checkpointing=False),
    )


def fault_point(where: str, step: int) -> None:
    """Fault injection for the kill tests: with ``DFMJAX_FAULT_KILL=<where>:<step>[:<delay_s>]``
    the process SIGKILLs itself at that point (``step``: after the step's update, before its
    log and checkpoint; ``ckpt``: ``delay_s`` (default 0.02 s) into writing the step's
    checkpoint, i.e. while orbax writes its temporary folder). Unset: nothing happens."""
    spec = os.environ.get("DFMJAX_FAULT_KILL", "")
    if not spec:
        return
    parts = spec.split(":")
    if parts[0] != where or int(parts[1]) != int(step):
        return
    import signal

    if where == "ckpt":
        import threading

        delay = float(parts[2]) if len(parts) > 2 else 0.02
        threading.Timer(delay, lambda: os.kill(os.getpid(), signal.SIGKILL)).start()
    else:
        os.kill(os.getpid(), signal.SIGKILL)


def save_checkpoint(mngr, step: int, params, opt_state) -> None:
    """Save ``{"params", "opt_state"}`` at ``step`` and wait for the commit (orbax writes a
    temporary folder and renames it once complete, so a kill mid-write leaves the previous
    checkpoint as the latest)."""
    import orbax.checkpoint as ocp

    fault_point("ckpt", step)
    mngr.save(step, args=ocp.args.StandardSave({"params": params, "opt_state": opt_state}), force=True)
    mngr.wait_until_finished()
    if jax.process_index() == 0:
        write_file_list(os.path.join(str(mngr.directory), str(int(step))))


# our own record of a committed step's files (size and sha256 of each), written atomically
# after orbax's commit: damaged or cut-short array files are found by reading bytes in Python,
# before orbax/tensorstore touch them (a tensorstore read of a damaged file fails on its own
# threads and prints tracebacks from them, whatever is caught here)
FILE_LIST = "dfmjax_files.json"


def _sha256(path: str) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_file_list(step_dir: str) -> str:
    """Write ``<step_dir>/dfmjax_files.json``: ``{"files": {relative path: [bytes, sha256]}}``
    of every file of a committed step (atomically). Returns its path."""
    files = {}
    for root, _, names in os.walk(step_dir):
        for n in names:
            p = os.path.join(root, n)
            rel = os.path.relpath(p, step_dir)
            if rel != FILE_LIST:
                files[rel] = [os.path.getsize(p), _sha256(p)]
    out = os.path.join(step_dir, FILE_LIST)
    atomic_write_text(out, json.dumps({"files": files}, indent=0, sort_keys=True))
    return out


def check_file_list(step_dir: str, required: bool = True) -> bool:
    """Compare a step's files with its :data:`FILE_LIST`.

    A step without the list (written before the record existed, or killed between orbax's
    commit and the record) cannot be checked, so a damaged array file in it would load as
    silently wrong weights: with ``required`` that is a :class:`CheckpointError` saying how to
    record the list of a trusted step (:func:`write_file_list`); otherwise ``False`` is returned.
    Raises :class:`CheckpointError` naming the first missing, cut-short or damaged file; ``True``
    when every file matches."""
    p = os.path.join(step_dir, FILE_LIST)
    if not os.path.exists(p):
        if not required:
            return False
        where = os.path.abspath(step_dir)
        raise _err("unverifiable checkpoint", where, f"no {FILE_LIST}, so a damaged array file would load "
                   "unnoticed (an older dfmjax wrote the step, or its save was killed before the list); use another "
                   "step or retrain, or record the list of files you trust: python -c \"from dfmjax.checkpoint "
                   f"import write_file_list as w; w('{where}')\"")
    try:
        with open(p) as f:
            files = json.load(f)["files"]
        items = sorted((str(k), int(v[0]), str(v[1])) for k, v in files.items())
    except (OSError, ValueError, KeyError, TypeError, IndexError, AttributeError):
        raise _err("corrupt checkpoint", p, "its file list is damaged; use another step or retrain") from None
    for rel, size, digest in items:
        f = os.path.join(step_dir, rel)
        if not os.path.isfile(f):
            raise _err("corrupt checkpoint", f, "a file of the checkpoint is missing; use another step or retrain")
        have = os.path.getsize(f)
        if have != size:
            raise _err("corrupt checkpoint", f, f"{have} bytes where {size} were written (cut short or "
                       "overwritten); use another step or retrain")
        if _sha256(f) != digest:
            raise _err("corrupt checkpoint", f, "its content differs from what was written (damaged); use "
                       "another step or retrain")
    return True


def _saved_param_shapes(step_dir: str) -> Optional[Dict[str, Tuple[int, ...]]]:
    """``param_shapes`` of the saved ``params`` read from orbax's ``default/_METADATA`` JSON
    (no array file is opened); ``None`` where that file holds no shapes (older orbax)."""
    p = os.path.join(step_dir, "default", "_METADATA")
    try:
        with open(p) as f:
            tree = json.load(f)["tree_metadata"]
        out = {}
        for entry in tree.values():
            keys = [str(k["key"]) for k in entry["key_metadata"]]
            if keys and keys[0] == "params":
                shape = entry["value_metadata"].get("write_shape")
                if shape is None:
                    return None
                out["/".join(keys[1:])] = tuple(int(d) for d in shape)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        raise _err("corrupt checkpoint", p, "orbax's tree metadata is missing or damaged; use another step "
                   "or retrain") from None
    if not out:
        raise _err("corrupt checkpoint", p, "the saved tree holds no 'params'")
    return out


def restore_checkpoint(mngr, step: int, params_like, opt_state_like, mesh=None):
    """``(params, opt_state)`` of ``step``, laid out like the given trees (to resume training).

    The step's files are checked against its :data:`FILE_LIST`; a step without the list (the
    training was killed between orbax's commit and the list) is restored with a warning, so that
    the run resumes. ``mesh``: a :class:`jax.sharding.Mesh`: restore as arrays replicated over it (whatever
    topology saved the checkpoint); ``None``: plain single-device arrays.
    """
    import orbax.checkpoint as ocp

    step_dir = os.path.join(str(mngr.directory), str(int(step)))
    if not check_file_list(step_dir, required=False):  # a save killed between orbax's commit and the list
        warnings.warn(f"{step_dir}: no {FILE_LIST} (an older dfmjax wrote it, or the save was killed before the "
                      "list): resuming from this step without checking its files", stacklevel=2)
    sharding = None
    if mesh is not None:
        from dfmjax.distributed import replicated_sharding, to_host

        sharding = replicated_sharding(mesh)
        params_like, opt_state_like = to_host((params_like, opt_state_like))

    def abstract(x):
        if not hasattr(x, "shape"):
            return x
        return jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype, sharding=sharding)

    tree = jax.tree_util.tree_map(abstract, {"params": params_like, "opt_state": opt_state_like})
    out = mngr.restore(step, args=ocp.args.StandardRestore(tree))
    return out["params"], out["opt_state"]


def _tree_metadata(step_dir: str):
    import orbax.checkpoint as ocp

    meta = ocp.StandardCheckpointer().metadata(os.path.join(step_dir, "default"))
    return getattr(meta, "item_metadata", meta)


def restore_on_local_device(mngr, step: int):
    """A checkpoint's whole tree on this process's first local device, whatever topology
    saved it (orbax refuses a plain restore when the saving devices are absent)."""
    import orbax.checkpoint as ocp

    tree = _tree_metadata(os.path.join(str(mngr.directory), str(int(step))))
    dev = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    abstract = jax.tree_util.tree_map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=dev), tree)
    return mngr.restore(step, args=ocp.args.StandardRestore(abstract))


# ---------------------------------------------------------------------------------------
# config.json
# ---------------------------------------------------------------------------------------
def read_config(workdir: str) -> TrainConfig:
    """The :class:`TrainConfig` of ``<workdir>/config.json``."""
    path = os.path.join(workdir, "config.json")
    try:
        with open(path) as f:
            return TrainConfig.from_dict(json.load(f))
    except FileNotFoundError:
        raise _err("not a dfmjax checkpoint", workdir, "no config.json (pass the training workdir)") from None
    except Exception as e:  # noqa: BLE001 - any parse problem is one line
        raise _err("unreadable training config", path, f"{type(e).__name__}: {e}") from None


def write_config(workdir: str, cfg: TrainConfig) -> None:
    """Write ``<workdir>/config.json`` atomically (creating the workdir)."""
    os.makedirs(workdir, exist_ok=True)
    atomic_write_text(os.path.join(workdir, "config.json"), json.dumps(cfg.to_dict(), indent=2, sort_keys=True))


# ---------------------------------------------------------------------------------------
# validation
# ---------------------------------------------------------------------------------------
_COMMIT_TEXT = "Checkpoint commit was successful to "


def _check_commit(step_dir: str, step: int) -> None:
    """orbax's commit markers: ``_CHECKPOINT_METADATA`` with a commit time, a ``default`` item
    folder, and (where present) complete ``commit_success.txt`` files."""
    meta = os.path.join(step_dir, "_CHECKPOINT_METADATA")
    try:
        with open(meta) as f:
            ok = "commit_timestamp_nsecs" in json.load(f)
    except (OSError, ValueError):
        ok = False
    if not ok:
        raise _err("checkpoint not committed", meta, "missing or incomplete commit metadata (the write was "
                   "interrupted or the file is damaged); use another step or retrain")
    if not os.path.isdir(os.path.join(step_dir, "default")):
        raise _err("corrupt checkpoint", step_dir, "no 'default' item folder")
    for sub, tail in (("", rf"/{int(step)}$"), ("default", r"/default$")):
        marker = os.path.join(step_dir, sub, "commit_success.txt")
        if not os.path.exists(marker):
            continue
        with open(marker, errors="replace") as f:
            text = f.read().strip()
        if not (text.startswith(_COMMIT_TEXT) and re.search(tail, text)):
            raise _err("checkpoint not committed", marker, "the commit marker is cut short or damaged (the write "
                       "was interrupted); use another step or retrain")


def param_shapes(tree) -> Dict[str, Tuple[int, ...]]:
    """``"feat1/block_0/..." -> shape`` of every leaf of a parameter tree (arrays or metadata)."""
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {"/".join(str(getattr(k, "key", getattr(k, "idx", k))) for k in path): tuple(getattr(v, "shape", np.shape(v)))
            for path, v in flat}


def _probe_mesh(n_min: int):
    """A unit icosphere with at least ``n_min + 2`` vertices (edge-midpoint subdivision)."""
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    while len(v) < n_min + 2:
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(e, axis=0, return_inverse=True)
        mid = len(v) + inv.reshape(3, -1).T
        v = np.concatenate([v, 0.5 * (v[uniq[:, 0]] + v[uniq[:, 1]])])
        a, b, c = f.T
        ab, bc, ca = mid.T
        f = np.concatenate([np.stack(x, 1) for x in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    return Mesh(v / np.linalg.norm(v, axis=1, keepdims=True), f, "probe")


@functools.lru_cache(maxsize=32)
def expected_param_shapes(model) -> Dict[str, Tuple[int, ...]]:
    """``path -> shape`` of every parameter that ``model``'s network initialises.

    Abstract (``jax.eval_shape``) initialisation on a small probe sphere, pre-processed
    into a throw-away cache (nothing is written to the user's cache).
    """
    mesh = _probe_mesh(basis_size(model))
    previous = cache.cache_dir() if cache._CACHE_DIR is not None else None
    with tempfile.TemporaryDirectory(prefix="dfmjax-probe-") as tmp:
        cache.set_cache_dir(tmp)
        try:
            inputs, basis = preprocess_mesh(mesh, model, basis_size(model))
            mod = model.backbone_module()
            rec = shape_record(mod.pad(inputs, mod.sizes(inputs)), basis.evecs, basis.evals, model.k)
        finally:
            cache.set_cache_dir(previous)
    abstract = jax.eval_shape(lambda r: init_params(jax.random.PRNGKey(0), model, r), rec)
    return param_shapes(abstract)


def _check_shapes(cfg: TrainConfig, have: Dict[str, Tuple[int, ...]], step_dir: str) -> None:
    try:
        want = expected_param_shapes(cfg.model)
    except DfmError as e:
        raise _err("checkpoint config unusable", step_dir, str(e)) from None
    missing = sorted(set(want) - set(have))
    extra = sorted(set(have) - set(want))
    wrong = sorted(k for k in set(want) & set(have) if tuple(want[k]) != tuple(have[k]))
    if not (missing or extra or wrong):
        return
    if wrong:
        eg = f"{wrong[0]} is {tuple(have[wrong[0]])} in the checkpoint, {tuple(want[wrong[0]])} for the config"
    elif missing:
        eg = f"{missing[0]} is missing"
    else:
        eg = f"{extra[0]} is not in the config's network"
    m = cfg.model
    raise _err("checkpoint does not fit its config", step_dir,
               f"{len(wrong)} parameters of another shape, {len(missing)} missing, {len(extra)} unexpected "
               f"(e.g. {eg}; config: backbone {m.backbone}, {dict(m.backbone_cfg)}, k={m.k})")


def validate_checkpoint(path: str) -> Tuple[TrainConfig, str, int]:
    """Check a checkpoint without loading its arrays; returns ``(cfg, workdir, step)``.

    ``path``: a training workdir (its latest step) or a ``<workdir>/checkpoints/<step>``
    folder. Checks, in this order: the folder and step exist; ``config.json`` parses into a
    :class:`TrainConfig`; orbax's commit markers are complete; the step has its
    :data:`FILE_LIST` and every file matches it (size and sha256: a flipped bit is found); the
    saved tree's metadata reads; it holds ``params`` whose every shape is the one the config's
    network initialises. Raises :class:`CheckpointError` (a :class:`~dfmjax.errors.DfmError`)
    with one line naming the file otherwise. Costs about a second (the files are hashed, no
    array is decoded).
    """
    workdir, step_dir, step = resolve_checkpoint(path, flag=None)
    cfg = read_config(workdir)
    _check_commit(step_dir, step)
    check_file_list(step_dir)
    shapes = _saved_param_shapes(step_dir)
    if shapes is None:
        try:
            shapes = param_shapes(_tree_metadata(step_dir)["params"])
        except Exception as e:  # noqa: BLE001 - orbax/tensorstore errors run to many lines
            raise _err("corrupt checkpoint", step_dir, f"its tree cannot be read ({type(e).__name__}: "
                       f"{str(e).strip().splitlines()[0][:200] if str(e).strip() else ''})") from None
    _check_shapes(cfg, shapes, step_dir)
    return cfg, workdir, step


def load_params(checkpoint: str) -> Tuple[TrainConfig, Any, int]:
    """``(TrainConfig, params, step)`` of a validated checkpoint (:func:`validate_checkpoint`).

    Restores on whatever devices exist (a checkpoint saved on a mesh or by several
    processes loads on one device); refuses weights that are not finite.
    """
    import orbax.checkpoint as ocp

    cfg, workdir, step = validate_checkpoint(checkpoint)
    step_dir = os.path.join(workdir, "checkpoints", str(step))
    mngr = manager(workdir)
    try:
        if dist.is_multiprocess():  # every process restores alike, onto its own device
            restored = restore_on_local_device(mngr, step)
        else:
            try:
                restored = mngr.restore(step, args=ocp.args.StandardRestore())
            except ValueError:  # saved on another device topology (a mesh, several processes)
                restored = restore_on_local_device(mngr, step)
    except Exception as e:  # noqa: BLE001
        first = str(e).strip().splitlines()[0][:300] if str(e).strip() else ""
        raise _err("corrupt checkpoint", step_dir, f"orbax cannot restore it ({type(e).__name__}: {first})") from None
    params = jax.tree_util.tree_map(jnp.asarray, restored["params"])
    # on the host with numpy: a jitted isfinite per leaf compiles once per distinct shape (seconds)
    bad = [k for k, v in zip(param_shapes(params), jax.tree_util.tree_leaves(params))
           if not np.isfinite(np.asarray(v)).all()]
    if bad:
        raise _err("checkpoint holds NaN/inf weights", step_dir,
                   f"{len(bad)} parameter arrays are not finite (first: {bad[0]}); the run diverged")
    return cfg, params, step
