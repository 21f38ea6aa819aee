"""Random smooth non-rigid deformations of a mesh, for training-time augmentation (issue 40).

A network on intrinsic inputs (WKS, the Laplacian's diffusion and gradients) sees a new pose
only through the change of metric it brings: stretch at the joints, bulging muscles. A
network trained on ten poses learns those ten metrics. :func:`smooth_deformation` draws a
new metric of the same kind on a training shape, keeping its vertices, faces and therefore
its ground truth, so that deformed copies can join the training set
(``experiments/make_deformed.py``):

1. a low-frequency displacement ``D = Phi[:, 1:m+1] @ A``: the first ``m`` non-constant
   Laplace-Beltrami eigenfunctions of the unit-area shape (which vary smoothly along the
   limbs and the trunk) with Gaussian 3-vector coefficients ``A`` of std ``amplitude``,
   mode ``j`` damped by ``sqrt(lambda_1 / lambda_j)``: a global bend, shear and stretch;
2. ``n_balls`` local scalings: a geodesic ball of radius ``ball_radius`` around a random
   vertex scaled about its centroid by a log-uniform factor in ``ball_factor``, with the
   smooth fall-off of :func:`dfmjax.perturb.scale_locally` (a thicker or thinner limb).

A draw that folds more than ``max_flipped`` of the faces (normal turned by more than 90°)
is retried at half the amplitude. Everything is numpy/scipy (non-differentiated
pre-processing) and a pure function of ``(mesh, seed, config)``.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, Tuple

import numpy as np
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, edge_graph, face_normals, normalize_area, total_area, unique_edges, vertex_areas
from dfmjax.perturb.displace import scale_ball
from dfmjax.spectral import laplacian_basis

__all__ = ["DeformConfig", "smooth_deformation", "edge_strain"]


@dataclasses.dataclass(frozen=True)
class DeformConfig:
    """Strength of :func:`smooth_deformation` (lengths on the unit-area scale of the shape).

    Attributes:
      n_modes: number of non-constant eigenfunctions that carry the displacement.
      amplitude: std of each mode's coefficient (a FAUST human is about 2.3 tall at unit area).
      n_balls: number of local scalings.
      ball_radius: geodesic radius of a local scaling.
      ball_factor: (low, high) range of the scale factor at a ball's centre (log-uniform).
      max_flipped: largest fraction of faces a draw may fold before it is retried weaker.
    """

    n_modes: int = 8
    amplitude: float = 0.08
    n_balls: int = 2
    ball_radius: float = 0.25
    ball_factor: Tuple[float, float] = (0.8, 1.25)
    max_flipped: float = 0.002


def edge_strain(before: Mesh, after: Mesh) -> float:
    """Mean ``|log(l_after / l_before)|`` over the edges of two meshes with the same faces,
    after bringing both to unit area (a pure change of scale has strain 0)."""
    if before.faces.shape != after.faces.shape or not np.array_equal(before.faces, after.faces):
        raise DfmError(f"edge_strain: {after.name} does not share the faces of {before.name}")
    e, _ = unique_edges(before.faces)
    a, b = normalize_area(before), normalize_area(after)
    la = np.linalg.norm(a.vertices[e[:, 0]] - a.vertices[e[:, 1]], axis=1)
    lb = np.linalg.norm(b.vertices[e[:, 0]] - b.vertices[e[:, 1]], axis=1)
    return float(np.mean(np.abs(np.log(np.maximum(lb, 1e-12) / np.maximum(la, 1e-12)))))


def _local_scalings(v: np.ndarray, f: np.ndarray, rng: np.random.Generator, cfg: DeformConfig) -> np.ndarray:
    graph = edge_graph(v, f)
    out = v
    lo, hi = np.log(cfg.ball_factor[0]), np.log(cfg.ball_factor[1])
    for _ in range(cfg.n_balls):  # a handful of balls, each a Dijkstra from one vertex
        centre = int(rng.integers(len(v)))
        out = scale_ball(out, graph, centre, cfg.ball_radius, float(np.exp(rng.uniform(lo, hi))))
    return out


def smooth_deformation(mesh: Mesh, seed, cfg: DeformConfig = DeformConfig()) -> Tuple[Mesh, Dict[str, float]]:
    """A random smooth deformation of ``mesh`` (same vertex order and faces, so the same
    ground truth), in the input's scale and position.

    Args:
      mesh: a valid triangle mesh, ``(n, 3)`` vertices.
      seed: anything ``numpy.random.default_rng`` takes; the same seed gives the same mesh.
      cfg: the strength.

    Returns:
      ``(deformed, stats)``: the new :class:`Mesh` (named ``<name>``) and
      ``{"edge_strain", "flipped", "amplitude"}`` (mean absolute log edge-length change at
      unit area, the fraction of faces folded, the amplitude finally used).
    """
    if cfg.n_modes < 1 or cfg.amplitude < 0 or cfg.n_balls < 0 or cfg.ball_radius <= 0:
        raise DfmError(f"smooth_deformation: bad configuration {cfg}")
    if mesh.n_vertices <= cfg.n_modes + 1:
        raise DfmError(f"{mesh.name}: {mesh.n_vertices} vertices is too few for {cfg.n_modes} deformation modes")
    area = total_area(mesh)
    w = vertex_areas(mesh)
    centre = (w[:, None] * mesh.vertices).sum(0) / w.sum()
    unit = normalize_area(mesh)
    v, f = unit.vertices, unit.faces
    basis = laplacian_basis(unit, cfg.n_modes + 1, use_cache=False, exact_k=True)
    phi = np.asarray(basis.evecs[:, 1:cfg.n_modes + 1], np.float64)
    # an eigenvector's sign is the solver's choice: fix it (positive inner product with a generic
    # quadratic of the unit-area coordinates) so that a seed gives the same deformation whatever
    # the solver, the scale or the position of the input
    probe = v @ np.array([0.57, 0.33, 0.75]) + (v ** 2) @ np.array([0.21, -0.47, 0.39]) + v[:, 0] * v[:, 1]
    phi = phi * np.where(((basis.mass * probe) @ phi) < 0, -1.0, 1.0)
    lam = np.maximum(np.asarray(basis.evals[1:cfg.n_modes + 1], np.float64), 1e-12)
    damp = np.sqrt(lam[0] / lam)
    rng = np.random.default_rng(seed)
    coeff = rng.standard_normal((cfg.n_modes, 3)) * damp[:, None]
    balls_seed = rng.integers(2 ** 31)
    n0 = face_normals(v, f)
    amp = cfg.amplitude
    for _ in range(6):  # halve the amplitude until the draw folds (almost) no face
        vn = _local_scalings(v + amp * (phi @ coeff), f, np.random.default_rng(balls_seed), cfg)
        flipped = float(np.mean(np.sum(face_normals(vn, f) * n0, axis=1) <= 0.0))
        if flipped <= cfg.max_flipped:
            break
        amp *= 0.5
    else:
        raise DfmError(f"{mesh.name}: every deformation draw folded {flipped:.1%} of the faces")
    out = mesh.replace(vertices=vn * np.sqrt(area) + centre)
    return out, {"edge_strain": edge_strain(mesh, out), "flipped": flipped, "amplitude": amp}
