"""Per-pair records of an evaluation, so that an interrupted run resumes instead of starting over.

:func:`dfmjax.evaluation.evaluate` with ``records_dir`` writes, as each pair (or
shape, for self-symmetry) is scored, one small ``.npz`` into that folder: the
per-landmark errors of every stage and kind and, when point maps are to be
saved, the point maps. Each file is written atomically and carries the pair's
names and a digest of everything that determines the result (network
parameters and config, refinement, geodesics, dataset root), so a rerun of the
same command reuses exactly the records of that command and recomputes
everything else; records of other settings are never mixed in.

Fault injection (tests): ``DFMJAX_FAULT_KILL_AFTER_RECORDS=N`` makes the process
SIGKILL itself right after writing its N-th record.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
from typing import Dict, Optional, Tuple

import numpy as np

from dfmjax.cache import atomic_save_npz, load_npz

__all__ = ["PairRecords", "settings_digest", "reusable_record"]

# rec[stage][kind] = (per-landmark errors, point map or None)
Record = Dict[str, Dict[str, Tuple[np.ndarray, Optional[np.ndarray]]]]


def settings_digest(params, **settings) -> str:
    """A digest of network parameters (bytes of every leaf) and JSON-able settings."""
    import jax

    h = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(params):
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(a.tobytes())
    h.update(json.dumps(settings, sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def reusable_record(path: str, key: Dict) -> Optional[Dict]:
    """The JSON record at ``path`` when every entry of ``key`` (code key, checkpoint, settings)
    equals the record's own; else None (missing, or made by other code or settings)."""
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        old = json.load(f)
    return old if all(old.get(k) == v for k, v in key.items()) else None


class PairRecords:
    """The records folder of one evaluation (``folder``) for settings ``digest``."""

    def __init__(self, folder: str, digest: str):
        self.folder = os.path.abspath(folder)
        self.digest = digest
        self.written = 0
        kill = os.environ.get("DFMJAX_FAULT_KILL_AFTER_RECORDS", "")
        self._kill_after = int(kill) if kill.strip().isdigit() else 0

    def _path(self, a: str, b: str) -> str:
        key = hashlib.sha256(f"{a}\0{b}".encode()).hexdigest()[:24]
        return os.path.join(self.folder, f"{key}.npz")

    def load(self, a: str, b: str) -> Optional[Record]:
        """The record of job ``(a, b)`` (``a == b``: a shape's self-symmetry), or None when there is
        none of these settings (absent, cut short, another run's)."""
        z = load_npz(self._path(a, b), expect=("names", "digest"))
        if z is None or list(z["names"]) != [a, b] or str(z["digest"]) != self.digest:
            return None
        rec: Record = {}
        for key, v in z.items():
            if key.endswith(".err"):
                stage, kind = key[: -len(".err")].split(".", 1)
                p2p = z.get(f"{stage}.{kind}.p2p")
                rec.setdefault(stage, {})[kind] = (v, None if p2p is None else p2p.astype(np.int64))
        return rec

    def save(self, a: str, b: str, rec: Record) -> None:
        arrays = {"names": np.array([a, b]), "digest": np.array(self.digest)}
        for stage, kinds in rec.items():
            for kind, (err, p2p) in kinds.items():
                arrays[f"{stage}.{kind}.err"] = np.asarray(err, np.float64)
                if p2p is not None:
                    arrays[f"{stage}.{kind}.p2p"] = np.asarray(p2p, np.int32)
        atomic_save_npz(self._path(a, b), **arrays)
        self.written += 1
        if self._kill_after and self.written >= self._kill_after:
            os.kill(os.getpid(), signal.SIGKILL)

    def remove(self) -> None:
        """Delete the folder (once the evaluation's outputs are written)."""
        shutil.rmtree(self.folder, ignore_errors=True)
