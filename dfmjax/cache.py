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
from typing import Callable, Dict, Optional

import numpy as np

__all__ = [
    "cache_dir",
    "set_cache_dir",
    "content_key",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_save_npz",
    "cached_arrays",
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


def atomic_write_bytes(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory."""
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".tmp-", suffix=os.path.basename(path))
    try:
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


def atomic_save_npz(path: str, **arrays: np.ndarray) -> None:
    """Save arrays as an ``.npz`` file atomically."""
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def cached_arrays(
    kind: str, key: str, compute: Callable[[], Dict[str, np.ndarray]], use_cache: bool = True
) -> Dict[str, np.ndarray]:
    """Return ``compute()``'s arrays, from ``<cache>/<kind>/<key>.npz`` when present.

    A corrupt entry (e.g. from an older format) is recomputed and replaced.
    """
    if not use_cache:
        return compute()
    path = os.path.join(cache_dir(), kind, key + ".npz")
    if os.path.exists(path):
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception:
            pass
    out = compute()
    atomic_save_npz(path, **out)
    return out
