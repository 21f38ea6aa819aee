"""What a match returns: :class:`MatchResult` and the names of its six point maps.

A record only (no computation), below both the matcher (:mod:`dfmjax.inference`) and the staged
run with its pair cache (:mod:`dfmjax.match_run`), which both build and read it.
"""

from __future__ import annotations

import dataclasses
from typing import Dict

import numpy as np

from dfmjax.fmaps import SixMaps

__all__ = ["POINT_MAPS", "MatchResult"]

#: the six point maps of a pair, each named by its direction: ``<kind>_<source><target>``
#: (``self_a``: a -> a)
POINT_MAPS = ("direct_ab", "direct_ba", "symmetric_ab", "symmetric_ba", "self_a", "self_b")


@dataclasses.dataclass(frozen=True)
class MatchResult:
    """The six functional maps (k x k, raw) and the point maps, raw and ZoomOut-refined.

    ``fmaps`` fields follow :class:`dfmjax.fmaps.SixMaps` with M = a, N = b.
    ``raw`` / ``refined``: point-map name (:data:`POINT_MAPS`) -> ``(n_src,) int64``.
    ``readout``: the same names, read out from the raw functional maps and the per-vertex
    features together (``Matcher(readout_feature_weight=w)``; empty when w = 0).
    ``confidence``: name -> a label-free score in ``[0, 1]`` of each refined map
    (:func:`dfmjax.candidates.confidence`; below ``CandidateConfig.warn_below``: likely failed).
    ``chosen``: name -> the candidate the refined map is (``"network"``, ``"axiomatic"``, ...).
    ``candidates``: candidate -> name -> its refined point map; ``energies``: candidate ->
    name -> label-free energies (:mod:`dfmjax.map_energy`).
    The last four are empty when the matcher refines no candidate besides the network's.
    """

    fmaps: SixMaps
    raw: Dict[str, np.ndarray]
    refined: Dict[str, np.ndarray]
    readout: Dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    confidence: Dict[str, float] = dataclasses.field(default_factory=dict)
    chosen: Dict[str, str] = dataclasses.field(default_factory=dict)
    candidates: Dict[str, Dict[str, np.ndarray]] = dataclasses.field(default_factory=dict)
    energies: Dict[str, Dict[str, Dict[str, float]]] = dataclasses.field(default_factory=dict)
