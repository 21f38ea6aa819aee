"""What every perturbation shares: the strength tables, the checks of its inputs, the
unit-area frame it works in, its seeded generator, and how its output is validated,
its landmarks carried and its distortion measured (:func:`_finish`)."""

from __future__ import annotations

import dataclasses
from typing import Dict, Mapping, Sequence, Tuple, Union

import numpy as np

from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, MeshError, face_areas, validate_mesh, vertex_areas
from dfmjax.perturb.record import Perturbed
from dfmjax.surface import deviation

__all__ = ["SeedLike", "KINDS", "LEVELS"]

SeedLike = Union[int, Sequence[int], np.random.SeedSequence]

KINDS: Tuple[str, ...] = ("noise", "shot_noise", "holes", "micro_holes", "local_scale", "sampling", "topology")
LEVELS: Tuple[int, ...] = (1, 2, 3, 4, 5)

# Strength tables, indexed by level - 1 (unit-area scale; "edge" = mean edge length).
NOISE_SIGMA = (0.08, 0.15, 0.22, 0.3, 0.4)  # isotropic Gaussian sigma, x edge
SHOT_FRACTION = (0.002, 0.004, 0.007, 0.011, 0.016)  # fraction of vertices spiked
SHOT_AMPLITUDE = (3.0, 4.0, 5.0, 6.5, 8.0)  # spike height along the normal, x edge
HOLE_RADIUS = (0.03, 0.045, 0.06, 0.08, 0.10)  # geodesic radius of each hole
MICRO_FRACTION = (0.004, 0.008, 0.012, 0.018, 0.025)  # fraction of vertices removed as micro-holes
LOCAL_SCALE = (1.15, 1.3, 1.5, 1.75, 2.0)  # scale factor at the centre of the region
SAMPLING_REMOVED = (0.1, 0.2, 0.3, 0.4, 0.5)  # fraction of vertices removed by edge collapses
SHORTCUT_RADIUS = (0.015, 0.025, 0.035, 0.045, 0.055)  # geodesic radius of the two glued discs


def _check_inputs(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int) -> Dict[str, np.ndarray]:
    if not isinstance(mesh, Mesh):
        raise DfmError(f"expected a dfmjax.mesh.Mesh, got {type(mesh).__name__}")
    validate_mesh(mesh)
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or int(level) not in LEVELS:
        raise DfmError(f"perturbation level must be an integer in 1..5, got {level!r}")
    out = {}
    for key, lm in landmarks.items():
        a = np.asarray(lm)
        if a.ndim != 1 or not np.issubdtype(a.dtype, np.integer):
            raise DfmError(f"{mesh.name}: landmarks {key!r} must be a 1-D integer array, got {a.dtype} {a.shape}")
        if a.size and (a.min() < 0 or a.max() >= mesh.n_vertices):
            raise DfmError(
                f"{mesh.name}: landmarks {key!r} index vertices {int(a.min())}..{int(a.max())}, "
                f"outside 0..{mesh.n_vertices - 1} (0-based indices expected)"
            )
        out[key] = a.astype(np.int64)
    return out


@dataclasses.dataclass(frozen=True)
class _Frame:
    """Unit-area frame of the input: unit = (x - centre) / scale."""

    centre: np.ndarray
    scale: float

    @staticmethod
    def of(mesh: Mesh) -> "_Frame":
        va = vertex_areas(mesh)
        centre = (va[:, None] * mesh.vertices).sum(0) / va.sum()
        return _Frame(centre, float(np.sqrt(face_areas(mesh.vertices, mesh.faces).sum())))

    def to_unit(self, v):
        return (v - self.centre) / self.scale

    def from_unit(self, v):
        return v * self.scale + self.centre


def _finish(kind, level, mesh, frame, v_unit, f_unit, v_new, f_new, p2p, landmarks, carried, params) -> Perturbed:
    """Validate, carry landmarks, measure distortion and build the record.

    ``carried``: None when every new vertex is an input vertex (``p2p`` is then
    injective and defines the carrying), else ``{key: (L,) new indices}``.
    """
    name = f"{mesh.name}~{kind}{level}"
    if carried is None and v_new is not v_unit and np.array_equal(v_new, v_unit[p2p]):
        out = Mesh(mesh.vertices[p2p], f_new, name)  # kept vertices: bit-exact input coordinates
    else:
        out = Mesh(frame.from_unit(v_new), f_new, name)
    try:
        validate_mesh(out)
    except MeshError as e:
        raise DfmError(f"{kind} level {level} on {mesh.name}: produced an invalid mesh ({e})") from None
    lms, kept = {}, {}
    if carried is None:
        new_of_old = np.full(mesh.n_vertices, -1, dtype=np.int64)
        new_of_old[p2p] = np.arange(len(p2p))
        for key, lm in landmarks.items():
            idx = new_of_old[lm]
            kept[key] = idx >= 0
            lms[key] = idx[kept[key]]
    else:
        for key, lm in landmarks.items():
            kept[key] = np.ones(lm.shape, dtype=bool)
            lms[key] = carried[key]
    distortion = deviation(v_unit, f_unit, v_new, f_new)
    return Perturbed(out, lms, kept, distortion, p2p, kind, int(level), params)


def _rng(seed: SeedLike) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        raise DfmError(
            "pass a seed (int, sequence of ints or SeedSequence), not a Generator: outputs must be reproducible"
        )
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError) as e:
        raise DfmError(f"invalid perturbation seed {seed!r}: {e}") from None


def _prepare(mesh, landmarks, level, seed):
    lms = _check_inputs(mesh, landmarks, level)
    frame = _Frame.of(mesh)
    v = frame.to_unit(mesh.vertices)
    f = np.asarray(mesh.faces, dtype=np.int64)
    return lms, frame, v, f, _rng(seed)
