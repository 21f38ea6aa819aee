"""Time and memory of a match, estimated from the vertex counts before any work starts.

:func:`estimate` gives a run's seconds and bytes (through proxies, :mod:`dfmjax.proxy`, or on the
full meshes), :func:`estimate_line` the one line ``dfmjax-match`` prints, and :func:`check_fits`
refuses a run that cannot fit in the memory this machine has (:func:`available_memory`), naming
the flag that makes it fit.
"""

from __future__ import annotations

import os
from typing import NamedTuple, Optional

from dfmjax.errors import DfmError
from dfmjax.progress import format_seconds
from dfmjax.proxy import PROXY_ABOVE, ProxyConfig

__all__ = ["Estimate", "estimate", "available_memory", "estimate_line", "check_fits"]

# Measured on this project's 2-core CPU while other jobs ran on it (as they usually do), cold (an
# empty cache, compilation included); docs/large_meshes.md gives the runs:
#: the default path (three candidates, guided refinement) on a pair of 5,000-vertex proxies (83 s
#: cold end to end for FAUST_r's 5k-vertex tr_reg_080/081 at load average 4.5)
FIXED_S = 110.0
#: per vertex of the full meshes: loading and checking, the proxy, the lift, writing maps and PLYs
#: (24 s for a pair of 125k-vertex meshes; estimates 134 s / 334 s against 131 s / 289 s measured
#: for the 125k and 1.12M pairs, benchmarks/results/large_meshes.json)
S_PER_VERTEX = 1.0e-4
#: the process and the 5,000-vertex pair's default path (0.82 GB peak for the 5k pair)
FIXED_BYTES = 1.0e9
#: per vertex of a full mesh on the proxy path (the mesh and its checks, the edge graph and
#: regions, the lift's tables and KD-tree, the outputs): the 1.12M-vertex pair peaked at 1.78 GB,
#: 0.44 KB per vertex over the 5k pair (first estimated at 2.5 KB from one 125k mesh in-process)
BYTES_PER_VERTEX = 0.6e3
#: per vertex of a mesh matched as it is: its eigensolve (shift-invert, ~140 eigenpairs; 6 KB per
#: vertex measured alone at 45k vertices), its bases and the refinement's buffers
DIRECT_BYTES_PER_VERTEX = 8.0e3
#: a pair matched as it is: the fixed part, the part quadratic in the sizes (the refinements'
#: nearest neighbours; 55 s at 5k x 5k) and the eigensolves (1.4 ms per vertex at 45k vertices)
DIRECT_FIXED_S, DIRECT_PAIR_S, DIRECT_S_PER_VERTEX = 40.0, 60.0, 1.5e-3


class Estimate(NamedTuple):
    """What a match will cost: ``seconds``, peak ``bytes``, the proxy settings it runs under
    (``None``: the meshes as they are)."""

    seconds: float
    bytes: float
    proxy: Optional[ProxyConfig]


def estimate(n_a: int, n_b: int, cfg: Optional[ProxyConfig], refines: bool = True) -> Estimate:
    """Time and memory of matching an ``n_a``- and an ``n_b``-vertex mesh with the default path,
    cold, on this project's 2-core CPU: through proxies under ``cfg``, or as they are
    (``cfg=None``). ``refines=False``: no refinement (the quadratic part is left out)."""
    n_a, n_b = int(n_a), int(n_b)
    if cfg is not None:
        m_a, m_b = min(n_a, cfg.n_vertices), min(n_b, cfg.n_vertices)
        scale = (m_a * m_b) / 25e6 if refines else 0.0  # the proxy pair's refinement: quadratic
        t = FIXED_S * (0.4 + 0.6 * scale) + S_PER_VERTEX * (n_a + n_b)
        return Estimate(t, FIXED_BYTES + BYTES_PER_VERTEX * (n_a + n_b), cfg)
    quad = DIRECT_PAIR_S * (n_a * n_b) / 25e6 if refines else 0.0
    t = DIRECT_FIXED_S + quad + DIRECT_S_PER_VERTEX * (n_a + n_b)
    return Estimate(t, FIXED_BYTES + DIRECT_BYTES_PER_VERTEX * (n_a + n_b), None)


def available_memory() -> Optional[float]:
    """Bytes this process may still use: ``MemAvailable`` of ``/proc/meminfo``, capped by a cgroup
    limit when there is one and by ``$DFMJAX_MEMORY_LIMIT`` (bytes, e.g. ``8e9``: a share of a
    machine others use too); ``None`` when none can be read."""
    avail = None
    env = os.environ.get("DFMJAX_MEMORY_LIMIT")
    if env:
        try:
            avail = float(env)
        except ValueError:
            raise DfmError(f"DFMJAX_MEMORY_LIMIT={env!r} is not a number of bytes (e.g. 8e9)") from None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    mem = float(line.split()[1]) * 1024
                    avail = mem if avail is None else min(avail, mem)
    except OSError:
        pass
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                raw = f.read().strip()
            if raw and raw != "max" and float(raw) < 1e18:
                used_path = path.replace("memory.max", "memory.current").replace("limit_in_bytes", "usage_in_bytes")
                with open(used_path) as f:
                    left = float(raw) - float(f.read().strip())
                avail = left if avail is None else min(avail, left)
        except (OSError, ValueError):
            continue
    return avail


def _gb(x: float) -> str:
    return f"{x / 1e9:.1f} GB"


def estimate_line(est: Estimate, n_a: int, n_b: int, available: Optional[float] = None) -> str:
    """The one line printed before the work: sizes, the path, the time and memory estimates."""
    if est.proxy is not None:
        how = (f"through proxies of about {est.proxy.n_vertices:,} vertices, maps lifted to every vertex "
               f"(--proxy off: as they are)")
    else:
        how = "as they are"
    mem = f"about {_gb(est.bytes)} of memory" + (f" ({_gb(available)} available)" if available else "")
    return (f"estimate: matching {int(n_a):,} and {int(n_b):,} vertices {how}: about {format_seconds(est.seconds)} "
            f"and {mem}, on a 2-core CPU, cold")


def check_fits(est: Estimate, n_a: int, n_b: int, available: Optional[float] = None, margin: float = 0.9) -> None:
    """Refuse (:class:`DfmError`) a run whose estimated memory exceeds ``margin`` of ``available``
    (default: :func:`available_memory`), naming the flag that makes it fit."""
    available = available_memory() if available is None else available
    if available is None or est.bytes <= margin * available:
        return
    big = max(int(n_a), int(n_b))
    if est.proxy is None:
        fit = estimate(n_a, n_b, ProxyConfig(above=0))
        fix = (f"match through proxies: --proxy on (or --proxy_above {min(big - 1, PROXY_ABOVE):,}), about "
               f"{_gb(fit.bytes)}")
        if fit.bytes > margin * available:
            fix = "no setting fits: decimate the meshes first"
    else:
        fix = "no setting fits: decimate the meshes first (or free memory)"
    raise DfmError(f"not enough memory to match {int(n_a):,} and {int(n_b):,} vertices: about {_gb(est.bytes)} "
                   f"needed, {_gb(available)} available; {fix}")
