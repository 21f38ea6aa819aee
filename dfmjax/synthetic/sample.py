"""One sample of the family: an articulated, resampled (:func:`dfmjax.remesh.remesh`),
re-ordered copy of the template with exact direct and mirrored landmarks."""

from __future__ import annotations

from typing import List, Sequence, Tuple, Union

import numpy as np

from dfmjax.mesh import Mesh
from dfmjax.remesh import remesh
from dfmjax.synthetic.rig import _axis_angle, _pose_transforms, _rig, _skeleton
from dfmjax.synthetic.template import template_landmarks

__all__ = ["generate_shape"]

SeedLike = Union[int, Sequence[int], np.random.Generator, np.random.SeedSequence, np.ndarray]


# ----------------------------------------------------------------------------------------
# Samples
# ----------------------------------------------------------------------------------------
def _streams(seed: SeedLike, k: int) -> List[np.random.Generator]:
    """``k`` independent numpy Generators from a seed.

    Ints, sequences of ints, ``SeedSequence`` objects and JAX keys (typed or raw ``uint32``)
    give the same streams every time; a ``Generator`` gives fresh streams (it is advanced).
    """
    if isinstance(seed, np.random.Generator):
        return list(seed.spawn(k))
    if isinstance(seed, np.random.SeedSequence):
        ss = np.random.SeedSequence(seed.entropy, spawn_key=seed.spawn_key, pool_size=seed.pool_size)
    elif isinstance(seed, (int, np.integer)):
        ss = np.random.SeedSequence(int(seed))
    else:
        try:  # a typed JAX key
            import jax

            if hasattr(seed, "dtype") and jax.dtypes.issubdtype(seed.dtype, jax.dtypes.prng_key):
                seed = jax.random.key_data(seed)
        except ImportError:  # pragma: no cover - jax is a dependency
            pass
        words = np.asarray(seed).astype(np.uint64).ravel()
        ss = np.random.SeedSequence([int(x) for x in words])
    return [np.random.default_rng(c) for c in ss.spawn(k)]


def _rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    return _axis_angle(np.asarray(axis, dtype=np.float64), angle)


def generate_shape(
    template: Tuple[Mesh, np.ndarray],
    seed: SeedLike,
    *,
    articulation: float = 1.0,
    yaw_deg: float = 20.0,
    tilt_deg: float = 4.0,
    scale_jitter: float = 0.05,
    translate: float = 0.02,
    resample: bool = True,
    collapse_frac: float = 0.06,
    relax_iters: int = 3,
    landmark_frac: float = 0.5,
    permute: bool = True,
    name: str = "shape",
) -> Tuple[Mesh, np.ndarray, np.ndarray]:
    """One sample of the family: an articulated, resampled, re-ordered copy of the template.

    Args:
      template: ``(mesh, sym)`` from :func:`generate_template`.
      seed: an int (or ints, a ``SeedSequence``/``Generator``, or a JAX key); the sample is a
        deterministic function of the seed and the keyword arguments.
      articulation: scales every joint's angle range (0: the template's pose).
      yaw_deg, tilt_deg: global rotation about the vertical (y) axis, then about a random
        horizontal axis, uniform in ``[-deg, deg]``.
      scale_jitter: the global scale is ``exp(u)``, ``u`` uniform in ``[-scale_jitter, scale_jitter]``.
      translate: global translation, each coordinate uniform in ``[-translate, translate]``.
      resample: resample the non-landmark vertices on the template surface
        (:func:`dfmjax.remesh.remesh`): a random fraction in ``[0.5, 1] * collapse_frac``
        of the vertices removed by edge collapses, Delaunay flips, ``relax_iters`` rounds
        of tangential relaxation projected onto the template surface; landmark vertices
        stay where they are. Off: the sample has the template's vertices and faces
        (re-ordered).
      landmark_frac: fraction of template mirror pairs used as landmarks
        (:func:`template_landmarks`; without resampling every vertex is a landmark).
      permute: give the sample its own random vertex order (and face order).
      name: the mesh name.

    Returns:
      ``(mesh, landmarks, sym_landmarks)``: the sample (``n' <= n`` vertices), and ``(L,)
      int64`` 0-based vertex indices into it: ``landmarks[i]`` is template landmark ``i``
      (``template_landmarks(sym, landmark_frac)[i]``, or template vertex ``i`` when
      ``resample=False``) and ``sym_landmarks[i]`` is its mirror image ``sym[landmark_i]``.
    """
    tmesh, sym = template
    sym = np.asarray(sym, dtype=np.int64)
    # independent streams, so that e.g. switching resampling off leaves the pose unchanged
    r_pose, r_glob, r_res, r_perm = _streams(seed, 4)
    weights = _rig(tmesh, sym)
    n = tmesh.n_vertices
    if resample:
        lm_t = template_landmarks(sym, landmark_frac)
        fixed = np.zeros(n, dtype=bool)
        fixed[lm_t] = True
        removed = r_res.uniform(0.5, 1.0) * float(collapse_frac)
        v, f, kept = remesh(tmesh.vertices, tmesh.faces, r_res, removed, fixed=fixed, relax_iters=int(relax_iters))
    else:
        lm_t = np.arange(n, dtype=np.int64)
        v, f, kept = tmesh.vertices.copy(), tmesh.faces.copy(), np.arange(n)
    # articulation by linear blend skinning
    A, t = _pose_transforms(_skeleton(), r_pose, float(articulation))
    w = weights[kept]
    v = np.einsum("nb,bij,nj->ni", w, A, v) + w @ t
    # global pose and scale jitter (about the centroid, which is then moved back)
    c = v.mean(axis=0)
    R = _rotation_about(np.array([0.0, 1.0, 0.0]), np.deg2rad(r_glob.uniform(-yaw_deg, yaw_deg)))
    phi = r_glob.uniform(0, 2 * np.pi)
    R = _rotation_about(np.array([np.cos(phi), 0.0, np.sin(phi)]), np.deg2rad(r_glob.uniform(-tilt_deg, tilt_deg))) @ R
    s = np.exp(r_glob.uniform(-scale_jitter, scale_jitter))
    v = s * (v - c) @ R.T + c + r_glob.uniform(-translate, translate, size=3)
    # template index -> sample index
    index_of = np.full(n, -1, dtype=np.int64)
    index_of[kept] = np.arange(len(kept))
    if permute:
        perm = r_perm.permutation(len(v))  # new vertex i is old vertex perm[i]
        inv = np.empty_like(perm)
        inv[perm] = np.arange(len(perm))
        v = v[perm]
        f = inv[f]
        f = f[r_perm.permutation(len(f))]
        roll = r_perm.integers(0, 3, size=len(f))
        f = np.stack([f[np.arange(len(f)), (roll + j) % 3] for j in range(3)], axis=1)
        index_of = np.where(index_of >= 0, inv[np.maximum(index_of, 0)], -1)
    lm = index_of[lm_t]
    lm_sym = index_of[sym[lm_t]]
    assert (lm >= 0).all() and (lm_sym >= 0).all(), "a landmark was removed"
    return Mesh(v, f, name=name), lm, lm_sym
