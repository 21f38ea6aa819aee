"""The re-sampling perturbation: a new vertex set and connectivity on the same surface
(:func:`dfmjax.remesh.remesh`), landmarks carried by the nearest point."""

from __future__ import annotations

from typing import Mapping, Optional

import numpy as np

from dfmjax.mesh import Mesh
from dfmjax.perturb.common import SAMPLING_REMOVED, SeedLike, _finish, _prepare
from dfmjax.perturb.record import Perturbed
from dfmjax.remesh import remesh
from dfmjax.surface import closest_on_surface, nearest_corner

__all__ = ["resample"]


def resample(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
             removed: Optional[float] = None, relax_iters: int = 3) -> Perturbed:
    """A different vertex set and connectivity on (nearly) the same surface.

    ``removed = SAMPLING_REMOVED[level - 1]`` of the vertices go by random
    (short-edge-biased, link-condition-checked) edge collapses to the midpoint;
    then Delaunay edge flips, and ``relax_iters`` rounds of tangential Laplacian
    relaxation, each followed by projection onto the input surface (all three by
    :func:`dfmjax.remesh.remesh`), so the
    output vertices lie on the input surface but (in general) on none of its
    vertices. Each landmark goes to the nearest point of the
    new surface, then to the nearest vertex of that face; all landmarks are kept.
    ``p2p_to_input`` maps each new vertex to the nearest input vertex (the same
    nearest-point rule on the input surface).
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    n = len(v)
    frac = SAMPLING_REMOVED[level - 1] if removed is None else float(removed)
    vn, fn, _ = remesh(v, f, rng, frac, relax_iters=relax_iters)
    carried = {}
    for key, lm in lms.items():
        _, pt, fc = closest_on_surface(vn, fn, v[lm])
        carried[key] = nearest_corner(vn, fn, pt, fc)
    _, pt, fc = closest_on_surface(v, f, vn)
    p2p = nearest_corner(v, f, pt, fc)
    return _finish("sampling", level, mesh, frame, v, f, vn, fn, p2p, lms, carried,
                   {"removed_fraction": 1.0 - len(vn) / n, "n_vertices": len(vn)})
