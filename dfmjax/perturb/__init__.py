"""SHREC'10-style perturbations of a mesh, carrying its ground-truth landmarks.

A package of one idea a module: :mod:`~dfmjax.perturb.record` (the :class:`Perturbed`
record), :mod:`~dfmjax.perturb.common` (strength tables, input checks, the unit-area
frame, validation and landmark carrying), :mod:`~dfmjax.perturb.surgery` (boundaries,
face removal, geodesic balls), and the perturbations: :mod:`~dfmjax.perturb.displace`
(noise, shot noise, local scaling), :mod:`~dfmjax.perturb.holes` (holes, micro-holes),
:mod:`~dfmjax.perturb.resampling` (on :mod:`dfmjax.remesh`) and
:mod:`~dfmjax.perturb.shortcut` (topology). Everything public is importable from
``dfmjax.perturb``; this module holds the dispatcher and the cache.

Every perturbation is a pure function of

* ``mesh``: a :class:`dfmjax.mesh.Mesh` (any scale; it is validated first),
* ``landmarks``: a mapping of names to ``(L,)`` integer arrays of 0-based vertex
  indices (e.g. ``{"direct": vts, "sym": sym_vts}``; each key may have its own L),
* ``seed``: a NumPy seed: an ``int``, a sequence of ints or a
  ``numpy.random.SeedSequence`` (a JAX key can be passed as
  ``np.asarray(jax.random.key_data(key))``). The perturbations are
  non-differentiated pre-processing, so they draw from a NumPy ``Generator``;
  the same (mesh, level, seed, parameters) always gives the same output, and the
  random draws do not depend on the level, so levels of one seed are nested
  (larger noise on the same noise field, larger holes around the same centres),
* ``level``: the strength, an int in 1..5,

and returns an immutable :class:`Perturbed` record: the new mesh (in the input's
scale and position), the carried landmarks (same keys), per-key ``kept`` masks,
a point map from the new mesh to the input, and a measured ``distortion``.

Landmarks whose vertex is removed (holes, micro-holes, the discs cut for a
topological shortcut, a piece cut off by a hole) are DROPPED, never guessed:
``kept[key]`` is an ``(L,) bool`` mask over the input rows and
``landmarks[key] == (carried landmarks of the kept rows)``, so row ``i`` of two
landmark files stays paired by selecting the same rows on the other shape
(``Perturbed.full_landmarks`` gives ``(L,)`` arrays with ``-1`` for dropped rows).

All parameters are expressed on the unit-area scale of the input (the mesh is
centred and scaled to total area 1 internally, then mapped back), so the same
level means the same strength on a FAUST human (area ~0.55) and on a TOSCA horse
(area ~7e4). ``distortion`` is measured on that scale: the mean two-sided
distance between the input and output surfaces (area-weighted over vertices and
face centroids of each surface, to the nearest point of the other surface; see
:func:`dfmjax.surface.surface_deviation`), in units of ``sqrt(input area)``. It is extrinsic: a topological
shortcut changes geodesics a lot but the surface only a little.

Every output passes :func:`dfmjax.mesh.validate_mesh` (no degenerate faces, no
non-manifold edges, no isolated vertices); a perturbation that cannot produce a
valid mesh raises :class:`dfmjax.errors.DfmError` with the reason, so a caller
can reject that (shape, kind, level, seed) and move on. Hole-cutting also removes
"bow-tie" vertices (two hole rims touching at a vertex), so every hole rim is a
simple loop, and keeps as many connected components as the input had (the
largest ones): a part cut off by a hole is dropped with its landmarks.
"""

from __future__ import annotations

from typing import Callable, Dict, Mapping

import numpy as np

from dfmjax.cache import cached_arrays, content_key
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh
from dfmjax.perturb.common import (
    HOLE_RADIUS, KINDS, LEVELS, LOCAL_SCALE, MICRO_FRACTION, NOISE_SIGMA, SAMPLING_REMOVED, SHORTCUT_RADIUS,
    SHOT_AMPLITUDE, SHOT_FRACTION, SeedLike, _rng,
)
from dfmjax.perturb.displace import add_noise, add_shot_noise, scale_locally
from dfmjax.perturb.holes import cut_holes, cut_micro_holes
from dfmjax.perturb.record import Perturbed
from dfmjax.perturb.resampling import resample
from dfmjax.perturb.shortcut import add_shortcut
from dfmjax.perturb.surgery import boundary_edges, boundary_loops, euler_characteristic
from dfmjax.surface import closest_points, surface_deviation

__all__ = [
    "KINDS",
    "LEVELS",
    "Perturbed",
    "perturb",
    "perturb_cached",
    "add_noise",
    "add_shot_noise",
    "cut_holes",
    "cut_micro_holes",
    "scale_locally",
    "resample",
    "add_shortcut",
    "boundary_edges",
    "boundary_loops",
    "euler_characteristic",
    "closest_points",
    "surface_deviation",
    "NOISE_SIGMA", "SHOT_FRACTION", "SHOT_AMPLITUDE", "HOLE_RADIUS", "MICRO_FRACTION", "LOCAL_SCALE",
    "SAMPLING_REMOVED", "SHORTCUT_RADIUS",
]

_FUNCS: Dict[str, Callable[..., Perturbed]] = {
    "noise": add_noise,
    "shot_noise": add_shot_noise,
    "holes": cut_holes,
    "micro_holes": cut_micro_holes,
    "local_scale": scale_locally,
    "sampling": resample,
    "topology": add_shortcut,
}


def perturb(mesh: Mesh, landmarks: Mapping[str, np.ndarray], kind: str, level: int, seed: SeedLike,
            **params) -> Perturbed:
    """Apply perturbation ``kind`` (one of :data:`KINDS`) at ``level`` (1..5).

    Extra keyword ``params`` go to the perturbation's function (e.g.
    ``n_holes=5`` for ``"holes"``). Raises :class:`DfmError` for an unknown kind,
    a bad level/landmark/seed, or when no valid mesh can be produced.
    """
    if kind not in _FUNCS:
        raise DfmError(f"unknown perturbation {kind!r}; choose one of {', '.join(KINDS)}")
    try:
        return _FUNCS[kind](mesh, landmarks, level, seed, **params)
    except TypeError as e:
        if "unexpected keyword" in str(e):
            raise DfmError(f"perturbation {kind!r}: {e}") from None
        raise


_CACHE_VERSION = 1  # bump when a perturbation's output changes


def _seed_key(seed: SeedLike):
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return [str(ss.entropy), list(map(int, ss.spawn_key))]


def perturb_cached(mesh: Mesh, landmarks: Mapping[str, np.ndarray], kind: str, level: int, seed: SeedLike,
                   use_cache: bool = True, **params) -> Perturbed:
    """:func:`perturb`, cached on disk under ``<cache>/perturb/`` keyed by the mesh
    content, the landmarks, kind, level, seed and parameters. Rejections
    (:class:`DfmError`) are not cached."""
    if isinstance(seed, np.random.Generator):
        _rng(seed)  # raises the same error as perturb
    keys = sorted(landmarks)
    key = content_key(
        np.asarray(mesh.vertices), np.asarray(mesh.faces), *[np.asarray(landmarks[k], dtype=np.int64) for k in keys],
        landmark_keys=keys, kind=kind, level=int(level) if isinstance(level, (int, np.integer)) else repr(level),
        seed=_seed_key(seed), params=params, version=_CACHE_VERSION, name=mesh.name,
    )
    arrays = cached_arrays(
        "perturb", key, lambda: perturb(mesh, landmarks, kind, level, seed, **params).to_arrays(), use_cache
    )
    return Perturbed.from_arrays(arrays)
