"""Perturbations that move vertices and keep the connectivity: Gaussian noise, shot noise
(spikes along the normal) and local scaling of a geodesic ball. Landmarks are unchanged."""

from __future__ import annotations

from typing import Mapping, Optional

import numpy as np
from scipy.sparse import csgraph

from dfmjax.mesh import Mesh, edge_graph, mean_edge_length, vertex_normals
from dfmjax.perturb.common import LOCAL_SCALE, NOISE_SIGMA, SHOT_AMPLITUDE, SHOT_FRACTION, SeedLike, _finish, _prepare
from dfmjax.perturb.record import Perturbed

__all__ = ["add_noise", "add_shot_noise", "scale_locally", "scale_ball"]


def add_noise(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
              sigma: Optional[float] = None) -> Perturbed:
    """Isotropic Gaussian noise on every vertex coordinate.

    ``sigma = NOISE_SIGMA[level - 1]`` mean edge lengths (unit-area scale) unless
    given. Vertices and faces keep their indices, so landmarks are unchanged.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    z = rng.standard_normal(v.shape)
    s = (NOISE_SIGMA[level - 1] if sigma is None else float(sigma)) * mean_edge_length(v, f)
    vn = v + s * z
    p2p = np.arange(len(v))
    return _finish("noise", level, mesh, frame, v, f, vn, f, p2p, lms, None, {"sigma_unit": s})


def add_shot_noise(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
                   fraction: Optional[float] = None, amplitude: Optional[float] = None) -> Perturbed:
    """A few large spikes: random vertices pushed outwards along their normals.

    ``round(fraction * n)`` vertices (at least 1; ``SHOT_FRACTION``), each moved
    by ``amplitude * U(0.5, 1.5)`` mean edge lengths (``SHOT_AMPLITUDE``).
    Landmarks are unchanged.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    n = len(v)
    order = rng.permutation(n)
    jitter = rng.uniform(0.5, 1.5, n)
    frac = SHOT_FRACTION[level - 1] if fraction is None else float(fraction)
    amp = (SHOT_AMPLITUDE[level - 1] if amplitude is None else float(amplitude)) * mean_edge_length(v, f)
    k = int(np.clip(round(frac * n), 1, n))
    idx = order[:k]
    vn = v.copy()
    vn[idx] += (amp * jitter[:k])[:, None] * vertex_normals(v, f, outward=True)[idx]
    p2p = np.arange(n)
    return _finish("shot_noise", level, mesh, frame, v, f, vn, f, p2p, lms, None,
                   {"spikes": idx, "amplitude_unit": amp})


def scale_ball(v: np.ndarray, graph, centre: int, radius: float, factor: float) -> np.ndarray:
    """``(n, 3)`` positions with the geodesic ball of ``radius`` around vertex ``centre`` scaled.

    A vertex at graph distance ``d < radius`` (``graph``: :func:`dfmjax.mesh.edge_graph`) moves to
    ``c + (x - c) * (1 + (factor - 1) * w)``, ``w = (1 - (d/r)^2)^2``, ``c`` the ``w``-weighted
    centroid of the ball; the others stay."""
    d = csgraph.dijkstra(graph, indices=centre, limit=radius)
    w = np.where(d < radius, (1.0 - (np.minimum(d, radius) / radius) ** 2) ** 2, 0.0)
    c = (w[:, None] * v).sum(0) / w.sum()
    return c + (v - c) * (1.0 + (factor - 1.0) * w)[:, None]


def scale_locally(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
                  radius: float = 0.15, factor: Optional[float] = None) -> Perturbed:
    """Smoothly scale a geodesic ball around a random vertex (a limb made thicker).

    Vertices within geodesic distance ``radius`` (unit-area scale) of the centre
    move to ``c + (x - c) * (1 + (factor - 1) * w)``, with ``w = (1 - (d/r)^2)^2``
    and ``c`` the ``w``-weighted centroid of the region; ``factor =
    LOCAL_SCALE[level - 1]``. Connectivity and landmarks are unchanged.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    centre = int(rng.integers(len(v)))
    s = LOCAL_SCALE[level - 1] if factor is None else float(factor)
    vn = scale_ball(v, edge_graph(v, f), centre, radius, s)
    return _finish("local_scale", level, mesh, frame, v, f, vn, f, np.arange(len(v)), lms, None,
                   {"centre": centre, "radius_unit": radius, "factor": s})
