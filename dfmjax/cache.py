"""Content-keyed on-disk cache with atomic writes.

Everything that is expensive and not differentiated (eigenbases, operators,
point-cloud pyramids, geodesics) is cached under one directory, chosen by
:func:`set_cache_dir`, else the ``DFMJAX_CACHE`` environment variable, else
``~/.cache/dfmjax``. Entries are keyed by a hash of the mesh content and the
parameters, so a changed mesh never reads a stale entry, and every file is
written to a temporary name and renamed into place, so a killed process never
leaves a half-written entry and concurrent workers never corrupt one.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import threading
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

__all__ = [
    "cache_dir",
    "set_cache_dir",
    "content_key",
    "file_mode",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_save_npz",
    "read_json_lines",
    "load_npz",
    "cached_arrays",
    "recording",
    "enable_compilation_cache",
]

_CACHE_DIR: Optional[str] = None


def set_cache_dir(path: Optional[str]) -> None:
    """Set the cache directory for this process (``None`` restores the default)."""
    global _CACHE_DIR
    _CACHE_DIR = None if path is None else os.path.abspath(os.path.expanduser(path))


def cache_dir() -> str:
    """The cache directory: :func:`set_cache_dir`, ``$DFMJAX_CACHE``, or ``~/.cache/dfmjax``."""
    if _CACHE_DIR is not None:
        return _CACHE_DIR
    env = os.environ.get("DFMJAX_CACHE")
    if env:
        return os.path.abspath(os.path.expanduser(env))
    return os.path.join(os.path.expanduser("~"), ".cache", "dfmjax")


def content_key(*arrays: np.ndarray, **params) -> str:
    """A hex digest of array contents (dtype, shape, bytes) and JSON-able parameters."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(params, sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


_UMASK_LOCK = threading.Lock()


def file_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give a new file: ``0o666`` less the umask.

    (``tempfile.mkstemp`` always creates ``0o600``; atomic writes restore the usual mode.)
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:  # no /proc: read the umask by setting it (and putting it back at once)
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory.

    The file gets the umask's mode (as ``open`` would), not ``mkstemp``'s ``0o600``.
    """
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str, text: str) -> None:
    """Write text atomically (see :func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode())


def read_json_lines(path: str) -> List[Dict[str, Any]]:
    """The records of a JSON-lines file (a run's history, a resumable cache), in order; a line cut
    by a kill (not valid JSON) is skipped, and a missing file has none."""
    if not os.path.isfile(path):
        return []
    out = []
    with open(path) as f:
        for line in f:
            try:
                out.append(json.loads(line))
            except ValueError:  # a line cut by a kill
                continue
    return out


def atomic_save_npz(path: str, **arrays: np.ndarray) -> None:
    """Save arrays as an ``.npz`` file atomically."""
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def load_json(path: str) -> Optional[dict]:
    """The JSON object of a file written by this package, ``None`` when it is missing, and
    ``{}`` when it is unreadable or cut short (the caller then rewrites it)."""
    if not os.path.isfile(path):
        return None
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return {}


def load_npz(path: str, expect: Sequence[str] = ()) -> Optional[Dict[str, np.ndarray]]:
    """All arrays of an ``.npz`` file, or ``None`` when it is missing, cut short or corrupt
    (every array is read, so zip CRC errors surface here) or lacks a key of ``expect``."""
    if not os.path.exists(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            out = {k: z[k] for k in z.files}
    except Exception:
        return None
    return out if all(k in out for k in expect) else None


def cached_arrays(
    kind: str, key: str, compute: Callable[[], Dict[str, np.ndarray]], use_cache: bool = True
) -> Dict[str, np.ndarray]:
    """Return ``compute()``'s arrays, from ``<cache>/<kind>/<key>.npz`` when present.

    A corrupt entry (cut short, or from an older format) is recomputed and replaced.
    """
    if not use_cache:
        _report(kind, False)
        return compute()
    path = os.path.join(cache_dir(), kind, key + ".npz")
    got = load_npz(path)
    _report(kind, got is not None)
    if got is not None:
        return got
    out = compute()
    atomic_save_npz(path, **out)
    return out


_RECORDERS: list = []


def _report(kind: str, hit: bool) -> None:
    for rec in _RECORDERS:
        rec.append((kind, bool(hit)))


class recording:
    """Collect ``(kind, hit)`` of every :func:`cached_arrays` call in a ``with`` block (what a
    stage read from the cache and what it computed, for progress lines)::

        with recording() as events:
            laplacian_basis(mesh, 30)
        events  # [("basis", True)]
    """

    def __enter__(self):
        self.events = []
        _RECORDERS.append(self.events)
        return self.events

    def __exit__(self, *exc):
        _RECORDERS.remove(self.events)
        return False


def enable_compilation_cache(min_compile_time_s: float = 1.0) -> Optional[str]:
    """Keep XLA's compiled programs in ``<cache>/jax`` (JAX's persistent compilation cache), so that
    a later process compiling the same function for the same shapes reads it instead (a rerun of a
    command, or any pair of meshes of the same padded sizes). Returns the folder, or ``None`` when
    this JAX cannot (the run goes on without it)."""
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir:
        return os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir  # the caller's
    path = os.path.join(cache_dir(), "jax")
    try:
        os.makedirs(path, exist_ok=True)
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    except Exception:  # an old JAX or a read-only cache: compile as usual
        return None
    return path
