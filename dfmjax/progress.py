"""Stage lines on stderr for long commands: what runs, how long it took, what came from the cache.

>>> progress = Progress()
>>> with progress.stage("eigenbasis and operators of tr_reg_080"):
...     shape = matcher.prepare(mesh)
eigenbasis and operators of tr_reg_080 ...
eigenbasis and operators of tr_reg_080: 3.1 s (cached: basis, dn_operators)

A stage prints one line when it starts and one when it ends, with its wall time and the on-disk
cache entries (:func:`dfmjax.cache.cached_arrays` kinds) it read or computed. ``Progress(False)``
prints nothing (``dfmjax-match --quiet``).
"""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Iterator, List, Optional, TextIO, Tuple

from dfmjax.cache import recording

__all__ = ["Progress", "format_seconds", "cache_note"]


def format_seconds(s: float) -> str:
    """``0.4 s``, ``12 s``, ``3 min 05 s``, ``1.2 h``."""
    s = float(s)
    if s < 10:
        return f"{s:.1f} s"
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{s / 3600:.1f} h"


def cache_note(events: List[Tuple[str, bool]]) -> str:
    """`` (cached: basis)``, `` (computed: basis, dn_operators; cached: proxy)`` or ``""``."""
    hit = sorted({k for k, h in events if h} - {k for k, h in events if not h})
    miss = sorted({k for k, h in events if not h})
    parts = ([f"computed: {', '.join(miss)}"] if miss else []) + ([f"cached: {', '.join(hit)}"] if hit else [])
    return f" ({'; '.join(parts)})" if parts else ""


class Progress:
    """Stage lines on ``stream`` (default stderr); ``enabled=False``: silent."""

    def __init__(self, enabled: bool = True, stream: Optional[TextIO] = None):
        self.enabled = bool(enabled)
        self._stream = stream

    @property
    def stream(self) -> TextIO:
        return self._stream or sys.stderr

    def line(self, text: str) -> None:
        """One line (when enabled)."""
        if self.enabled:
            print(text, file=self.stream, flush=True)

    @contextlib.contextmanager
    def stage(self, what: str, note: str = "") -> Iterator[dict]:
        """Announce ``what``, run the block, then print its time and cache use. The block may
        set ``info["note"]`` (yielded dict) to add to the closing line (e.g. ``"from the pair
        cache"``)."""
        info = {"note": note}
        if self.enabled:
            self.line(f"{what} ...")
        t0 = time.perf_counter()
        with recording() as events:
            yield info
        if self.enabled:
            extra = f", {info['note']}" if info.get("note") else ""
            self.line(f"{what}: {format_seconds(time.perf_counter() - t0)}{cache_note(events)}{extra}")
