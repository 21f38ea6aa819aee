"""A process-pool ``map`` with a progress bar, for non-differentiated pre-processing.

Workers only ever write cache entries atomically (:mod:`dfmjax.cache`), so
several of them preparing the same dataset never corrupt each other's output.
"""

from __future__ import annotations

import sys
from typing import Any, Callable, List, Sequence


def map_with_progress(
    fn: Callable[[Any], Any], items: Sequence[Any], desc: str = "", progress: bool = True, workers: int = 1
) -> List[Any]:
    """``[fn(x) for x in items]`` in order, over ``workers`` processes, with a tqdm bar.

    ``fn`` must be a module-level function (picklable). With ``workers <= 1``
    everything runs in this process.
    """
    from tqdm import tqdm

    items = list(items)
    show = progress and len(items) > 1
    bar = tqdm(total=len(items), desc=desc, disable=not show, file=sys.stderr, dynamic_ncols=True)
    try:
        if workers <= 1 or len(items) <= 1:
            out = []
            for x in items:
                out.append(fn(x))
                bar.update(1)
            return out
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # never fork a process that has started JAX threads
        with ctx.Pool(min(workers, len(items))) as pool:
            out = []
            for r in pool.imap(fn, items, chunksize=1):
                out.append(r)
                bar.update(1)
            return out
    finally:
        bar.close()
