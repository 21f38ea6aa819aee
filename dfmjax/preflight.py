"""Checks the scripts run before any work: flags, output locations, checkpoints, meshes vs the model.

Every check raises :class:`~dfmjax.errors.DfmError` with one line of the form
``<what> (<file or flag>): <why>``, which the command-line tools print as
``error: ...`` and exit with status 2, having written nothing. The checks are
cheap (no eigenbasis of the user's shapes, no compilation), so a mistake is
reported in seconds instead of after the work it would have spoiled.
"""

from __future__ import annotations

import os
import tempfile
from typing import Iterable, Optional, Sequence, Tuple

from dfmjax.pretrained import resolve_checkpoint  # re-exported: the one resolver of a --checkpoint value
from dfmjax.batching import basis_size
from dfmjax.checkpoint import load_params, read_config
from dfmjax.errors import DfmError
from dfmjax.refine import CONSENSUS_KINDS
from dfmjax.zoomout import zoomout_flops

__all__ = [
    "check_required",
    "problem",
    "check_int",
    "check_float",
    "check_refinement",
    "check_output_file",
    "check_output_dir",
    "basis_need",
    "check_vertex_counts",
    "resolve_checkpoint",
    "checkpoint_config",
    "check_checkpoint",
    "zoomout_seconds",
    "slow_zoomout_warning",
]


def problem(what: str, where: str, why: str) -> DfmError:
    """The error for one bad input: ``<what> (<where>): <why>``."""
    return DfmError(f"{what} ({where}): {why}")


# ---- flags -------------------------------------------------------------------------------
def check_required(flag_values, *names: str) -> None:
    """Each of ``names`` (absl flag names, without ``--``) must be set on ``flag_values``."""
    for f in names:
        if not getattr(flag_values, f):
            raise DfmError(f"--{f} is required")


def check_int(flag: str, value, lo: Optional[int] = None, hi: Optional[int] = None, why: str = "") -> None:
    """``value`` must lie in ``[lo, hi]`` (either bound optional); ``flag`` is named ``--x``."""
    if value is None:
        return
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        rng = (f"must be in {lo}..{hi}" if lo is not None and hi is not None
               else f"must be >= {lo}" if lo is not None else f"must be <= {hi}")
        raise problem("bad flag value", flag, f"{value} {rng}" + (f" ({why})" if why else ""))


def check_float(flag: str, value, lo: Optional[float] = None, hi: Optional[float] = None, why: str = "") -> None:
    """:func:`check_int` for a float flag; NaN is refused too."""
    if value is not None and value != value:
        raise problem("bad flag value", flag, f"{value} is not a number")
    check_int(flag, value, lo, hi, why)


def check_pair_consensus(flag: str, kinds, symmetric: str = "zoomout") -> tuple:
    """A ``--pair_consensus`` list of map kinds as :class:`dfmjax.refine.RefineConfig` takes it
    (a tuple without repeats); anything but the kinds of :data:`dfmjax.refine.CONSENSUS_KINDS`,
    or a consensus with composed symmetric maps, is refused."""
    kinds = tuple(dict.fromkeys(kinds or ()))
    if any(k not in CONSENSUS_KINDS for k in kinds) or (kinds and symmetric != "zoomout"):
        raise problem(f"bad value {','.join(kinds)!r}", flag,
                      f"list map kinds among {', '.join(CONSENSUS_KINDS)} (with the symmetric maps refined by ZoomOut)")
    return kinds


# ---- output locations ----------------------------------------------------------------------
def _existing_ancestor(path: str) -> str:
    p = path
    while not os.path.lexists(p):
        parent = os.path.dirname(p)
        if parent == p:
            break
        p = parent
    return p


def _probe_writable(folder: str, flag: str, target: str) -> None:
    """Create and remove a temporary file in ``folder`` (as root, permission bits say nothing)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".dfmjax-write-test-")
    except OSError as e:
        raise problem("output location not writable", flag,
                      f"{target}: cannot create files in {folder} ({e.strerror or e})") from None
    os.close(fd)
    os.unlink(tmp)


def _check_creatable_dir(path: str, flag: str, target: str) -> None:
    a = _existing_ancestor(path)
    if not os.path.isdir(a):
        raise problem("output location not usable", flag, f"{target}: {a} is a file, not a folder")
    _probe_writable(a, flag, target)


def check_output_file(path: Optional[str], flag: str) -> None:
    """``path`` can be written as a file: not a folder, and its folder exists or can be created
    in a writable place. Nothing is created."""
    if not path:
        return
    p = os.path.abspath(path)
    if os.path.isdir(p) or path.endswith(os.sep):
        raise problem("output is a folder", flag, f"{path} is a directory; give a file name")
    if os.path.lexists(p) and not os.path.isfile(p):
        raise problem("output not a regular file", flag, f"{path} exists and is not a regular file")
    _check_creatable_dir(os.path.dirname(p), flag, path)


def check_output_dir(path: Optional[str], flag: str) -> None:
    """``path`` is a writable folder or can be created as one. Nothing is created."""
    if not path:
        return
    p = os.path.abspath(path)
    if os.path.lexists(p) and not os.path.isdir(p):
        raise problem("output folder is a file", flag, f"{path} exists and is not a directory")
    _check_creatable_dir(p, flag, path)


def check_refinement(k_refine: int, k: int, step: int, step_flag: str) -> None:
    """ZoomOut's flags against the model's map size ``k``: ``--k_refine`` is 0 (no refinement)
    or above ``k``, and the step (flag ``step_flag``) fits in the ``k_refine - k`` added."""
    if 0 < k_refine <= k:
        raise problem("bad flag value", "--k_refine", f"{k_refine}: ZoomOut refines the model's k={k} maps up to "
                      f"--k_refine, so it must exceed {k} (or be 0: no refinement)")
    if k_refine and step > k_refine - k:
        raise problem("bad flag value", step_flag, f"{step}: larger than the {k_refine - k} eigenfunctions ZoomOut "
                      f"adds from k={k} to --k_refine {k_refine}")


# ---- meshes against the model ---------------------------------------------------------------
def basis_need(model, k_refine: int = 0) -> Tuple[int, str]:
    """Eigenpairs a matcher computes per shape (so the least vertex count) and what asks for them."""
    k_eig = int(getattr(model.backbone_config(), "k_eig", 0) or 0)
    parts = [f"the model's k={model.k}"] + ([f"the backbone's k_eig={k_eig}"] if k_eig else [])
    if k_refine:
        parts.append(f"--k_refine {k_refine}")
    return basis_size(model, int(k_refine)), ", ".join(parts)


def check_vertex_counts(meshes: Iterable[Tuple[str, int]], need: int, reason: str, hint: str = "") -> None:
    """Every ``(file, n_vertices)`` must have at least ``need`` vertices (one eigenpair a vertex)."""
    for where, n in meshes:
        if n < need:
            raise problem("mesh too small for the requested basis", where,
                          f"{n} vertices, at least {need} needed (one per eigenpair: {reason})"
                          + (f"; {hint}" if hint else ""))


# ---- checkpoints --------------------------------------------------------------------------


def checkpoint_config(path: str, flag: str = "--checkpoint"):
    """The :class:`~dfmjax.train_config.TrainConfig` of a checkpoint, from its ``config.json``
    alone (:func:`resolve_checkpoint`'s checks; no array read, no network traced), so the checks
    that need only the config (basis sizes against the meshes) come before the seconds that
    :func:`check_checkpoint` takes."""
    workdir, _, _ = resolve_checkpoint(path, flag)
    return read_config(workdir)


def check_checkpoint(path: str, flag: str = "--checkpoint"):
    """Load a checkpoint after checking it: it exists and the step exists (naming ``flag``, before
    JAX starts: :func:`resolve_checkpoint`), then :func:`dfmjax.checkpoint.load_params`'s own
    validation (commit markers, parameter shapes against the config's network, finite weights).

    Returns ``(TrainConfig, params, step)``.
    """
    _, step_dir, _ = resolve_checkpoint(path, flag)
    return load_params(step_dir)


# ---- cost estimates -----------------------------------------------------------------------
# ZoomOut's measured throughput on this project's 2-core CPU (benchmarks/results/zoomout.json:
# nominal zoomout_flops over wall time, median of 20 FAUST_r pairs): 138 GFLOP/s.
ZOOMOUT_FLOPS_PER_S = 1.38e11


def zoomout_seconds(sizes: Sequence[Tuple[int, int]], k: int, k_end: int, step: int) -> float:
    """Estimated ZoomOut time of point maps between shapes of ``(n_src, n_tgt)`` vertices."""
    if k_end <= k:
        return 0.0
    return sum(zoomout_flops(a, b, k, k, k_end, step) for a, b in sizes) / ZOOMOUT_FLOPS_PER_S


def _fmt_time(s: float) -> str:
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.0f} min" if s >= 60 else f"{s:.0f} s"


def slow_zoomout_warning(sizes: Sequence[Tuple[int, int]], k: int, k_end: int, step: int, what: str,
                         threshold_s: float = 120.0) -> Optional[str]:
    """A warning line when ZoomOut of these maps is estimated above ``threshold_s``, else None."""
    t = zoomout_seconds(sizes, k, k_end, step)
    if t < threshold_s:
        return None
    return (f"ZoomOut {k}->{k_end} (step {step}) on {what} will take about {_fmt_time(t)} on a 2-core CPU "
            f"(estimate: dfmjax.zoomout.zoomout_flops at the measured {ZOOMOUT_FLOPS_PER_S / 1e9:.0f} GFLOP/s); "
            "there is no progress output while it runs; --k_refine 0 gives the raw maps in seconds")
