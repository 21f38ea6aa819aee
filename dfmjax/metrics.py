"""The standard correspondence error (Kim et al. 2011) and cumulative error curves.

For a point map ``p2p_ab`` (length ``n_a``, indices into b) and ground-truth
landmark pairs ``(s_i on a, t_i on b)``, the error at landmark ``i`` is the
geodesic distance on b between ``p2p_ab[s_i]`` and ``t_i``, divided by
sqrt(area of b). A map's error is the mean over landmarks; a method's error the
mean over pairs; reported x100 (docs/method.md §4).
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from dfmjax.datasets import GroundTruth
from dfmjax.geodesic import GeodesicDistances

__all__ = [
    "landmark_errors",
    "map_error",
    "cumulative_curve",
    "DEFAULT_THRESHOLDS",
]

DEFAULT_THRESHOLDS = np.linspace(0.0, 0.25, 101)


def landmark_errors(p2p_ab: np.ndarray, gt: GroundTruth, geo_b: GeodesicDistances) -> np.ndarray:
    """Per-landmark normalised geodesic errors ``(L,) float64`` (NOT x100).

    Args:
      p2p_ab: ``(n_a,) int`` point map from a to b.
      gt: landmark pairs, ``gt.src`` on a and ``gt.tgt`` on b.
      geo_b: geodesic distances on the target b.
    """
    p2p_ab = np.asarray(p2p_ab, dtype=np.int64)
    pred = p2p_ab[gt.src]
    return geo_b.pairwise(gt.tgt, pred) / geo_b.sqrt_area


def map_error(p2p_ab: np.ndarray, gt: GroundTruth, geo_b: GeodesicDistances) -> float:
    """Mean normalised geodesic error of a point map, x100."""
    return float(100.0 * landmark_errors(p2p_ab, gt, geo_b).mean())


def cumulative_curve(errors: np.ndarray, thresholds: Optional[np.ndarray] = None) -> np.ndarray:
    """Fraction of landmarks whose normalised error is <= each threshold, ``(T,)``."""
    t = DEFAULT_THRESHOLDS if thresholds is None else np.asarray(thresholds)
    e = np.sort(np.asarray(errors, dtype=np.float64).ravel())
    return np.searchsorted(e, t, side="right") / max(len(e), 1)
