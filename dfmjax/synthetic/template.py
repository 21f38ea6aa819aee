"""The family's template: an exactly mirror-symmetric humanoid (a quad cage along a
skeleton, Catmull-Clark subdivided, triangulated symmetrically), its mirror partners
and its landmark subset."""

from __future__ import annotations

import functools
from typing import List, Sequence, Tuple

import numpy as np
from scipy.spatial import cKDTree

from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, signed_volume

__all__ = ["generate_template", "template_landmarks", "mirror_faces"]

_MIRROR = np.array([-1.0, 1.0, 1.0])


# ----------------------------------------------------------------------------------------
# The control cage: a quad mesh modelled by extruding faces along a skeleton
# ----------------------------------------------------------------------------------------
class _Cage:
    """A closed quad mesh under construction (positions in a list, quads as index lists)."""

    def __init__(self):
        self.v: List[np.ndarray] = []
        self.q: List[List[int]] = []

    def add(self, p) -> int:
        self.v.append(np.asarray(p, dtype=np.float64))
        return len(self.v) - 1

    def centroid(self, fi: int) -> np.ndarray:
        return np.mean([self.v[i] for i in self.q[fi]], axis=0)

    def nearest_face(self, p) -> int:
        c = np.array([self.centroid(f) for f in range(len(self.q))])
        return int(np.argmin(np.linalg.norm(c - np.asarray(p), axis=1)))

    def extrude(self, faces: Sequence[int], center, old_frame, new_frame, radii) -> List[int]:
        """Extrude a region of faces to a new cross-section; returns the region's new faces.

        Every region vertex gets a copy placed at ``center + ru * a * u_new + rv * b * v_new``
        where ``(a, b)`` are its coordinates in ``old_frame = (u_old, v_old)`` about the
        region centroid, normalised to [-1, 1]. Each boundary edge ``a -> b`` of the region
        gets the side quad ``(a, b, b', a')`` (orientation consistent with the region's).
        """
        faces = list(faces)
        verts = sorted({i for f in faces for i in self.q[f]})
        pos = np.array([self.v[i] for i in verts])
        c_old = pos.mean(axis=0)
        u_old, v_old = (np.asarray(x, dtype=np.float64) for x in old_frame)
        u_new, v_new = (np.asarray(x, dtype=np.float64) for x in new_frame)
        a = (pos - c_old) @ u_old
        b = (pos - c_old) @ v_old
        a = a / np.abs(a).max()
        b = b / np.abs(b).max()
        ru, rv = radii
        copy = {}
        for i, ai, bi in zip(verts, a, b):
            copy[i] = self.add(np.asarray(center) + ru * ai * u_new + rv * bi * v_new)
        half = {(f[k], f[(k + 1) % 4]) for fi in faces for f in [self.q[fi]] for k in range(4)}
        boundary = sorted((x, y) for (x, y) in half if (y, x) not in half)
        for x, y in boundary:
            self.q.append([x, y, copy[y], copy[x]])
        for fi in faces:
            self.q[fi] = [copy[i] for i in self.q[fi]]
        return faces


def _frame_about_z(angle: float, side: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, n) with n the bone direction ``(side sin a, -cos a, 0)`` and v = z."""
    n = np.array([side * np.sin(angle), -np.cos(angle), 0.0])
    u = np.array([side * np.cos(angle), np.sin(angle), 0.0])
    return u, np.array([0.0, 0.0, 1.0]), n


# Figure design (left side, x > 0; the right side is its mirror image). Units: ~unit height.
_ARM_ANGLE = np.deg2rad(48.0)  # A-pose: angle of the arms from the vertical
_SHOULDER = np.array([0.118, 0.765, 0.0])
_HIP = np.array([0.058, 0.47, 0.0])
_TORSO_RINGS = [  # (y, half width, half depth)
    (0.50, 0.090, 0.064),
    (0.62, 0.082, 0.058),
    (0.72, 0.098, 0.064),
    (0.80, 0.106, 0.056),
]
_LEG = [  # (center, (radius along x, radius along z))
    ((0.064, 0.43, 0.000), (0.056, 0.064)),
    ((0.069, 0.34, 0.000), (0.049, 0.054)),
    ((0.073, 0.26, 0.002), (0.039, 0.044)),
    ((0.075, 0.17, -0.006), (0.039, 0.046)),
    ((0.077, 0.065, 0.000), (0.028, 0.033)),
    ((0.077, 0.000, -0.008), (0.032, 0.038)),
]
_FOOT = [  # (center, (radius along x, radius along y))
    ((0.078, 0.024, 0.085), (0.034, 0.024)),
    ((0.079, 0.015, 0.135), (0.032, 0.013)),
]
_ARM = [  # (distance along the bone from the shoulder, (radius in the xy plane, radius along z))
    (0.020, (0.048, 0.054)),
    (0.085, (0.042, 0.045)),
    (0.170, (0.033, 0.036)),
    (0.230, (0.034, 0.036)),
    (0.290, (0.025, 0.027)),
    (0.335, (0.015, 0.038)),
    (0.395, (0.010, 0.026)),
]
_HEAD = [  # (center, (radius along x, radius along z))
    ((0.0, 0.830, 0.000), (0.038, 0.038)),
    ((0.0, 0.865, 0.006), (0.035, 0.037)),
    ((0.0, 0.900, 0.012), (0.058, 0.068)),
    ((0.0, 0.950, 0.002), (0.064, 0.074)),
    ((0.0, 0.995, -0.004), (0.042, 0.050)),
]
_NOSE = ((0.0, 0.918, 0.096), (0.017, 0.015))


def _build_cage() -> Tuple[np.ndarray, np.ndarray]:
    """The control cage of the figure: ``(vertices (n, 3), quads (f, 4))``, mirror-symmetric."""
    cg = _Cage()
    rings = []
    for y, w, d in _TORSO_RINGS:
        pts = [(-w, y, -d), (0.0, y, -d), (w, y, -d), (w, y, d), (0.0, y, d), (-w, y, d)]
        rings.append([cg.add(p) for p in pts])
    for lo, hi in zip(rings[:-1], rings[1:]):
        for i in range(6):
            j = (i + 1) % 6
            cg.q.append([lo[i], lo[j], hi[j], hi[i]])
    r0, rt = rings[0], rings[-1]
    bottom_l = len(cg.q)
    cg.q.append([r0[2], r0[1], r0[4], r0[3]])  # x > 0
    bottom_r = len(cg.q)
    cg.q.append([r0[1], r0[0], r0[5], r0[4]])  # x < 0
    top = [len(cg.q), len(cg.q) + 1]
    cg.q.append([rt[0], rt[1], rt[4], rt[5]])
    cg.q.append([rt[1], rt[2], rt[3], rt[4]])
    ex, ey, ez = np.eye(3)
    mid_y = 0.5 * (_TORSO_RINGS[-2][0] + _TORSO_RINGS[-1][0])

    for side, bottom in ((1.0, bottom_l), (-1.0, bottom_r)):
        s = np.array([side, 1.0, 1.0])
        # leg: from the bottom cap down to the sole
        face = [bottom]
        for c, r in _LEG:
            face = cg.extrude(face, s * np.array(c), (ex, ez), (ex, ez), r)
        # foot: the front face of the last leg segment, extruded forwards
        c_ankle = s * np.array([_LEG[-1][0][0], 0.5 * (_LEG[-2][0][1] + _LEG[-1][0][1]), 0.03])
        face = [cg.nearest_face(c_ankle)]
        for c, r in _FOOT:
            face = cg.extrude(face, s * np.array(c), (ex, ey), (ex, ey), r)
        # arm: the side face of the top torso segment, extruded along the A-pose bone
        w = 0.5 * (_TORSO_RINGS[-2][1] + _TORSO_RINGS[-1][1])
        face = [cg.nearest_face(np.array([side * w, mid_y, 0.0]))]
        u, v, n = _frame_about_z(_ARM_ANGLE, side)
        old = (ey, ez)
        for t, r in _ARM:
            face = cg.extrude(face, s * _SHOULDER + t * n, old, (u, v), r)
            old = (u, v)
    # neck and head: the top cap (two quads meeting on the midline), extruded upwards
    face = top
    for c, r in _HEAD:
        face = cg.extrude(face, np.array(c), (ex, ez), (ex, ez), r)
    # nose: the two front faces of the jaw-to-cranium segment
    y_nose = 0.5 * (_HEAD[2][0][1] + _HEAD[3][0][1])
    zf = _HEAD[2][1][1]
    nose = [cg.nearest_face((0.03, y_nose, zf)), cg.nearest_face((-0.03, y_nose, zf))]
    cg.extrude(nose, np.array(_NOSE[0]), (ex, ey), (ex, ey), _NOSE[1])
    v = np.array(cg.v)
    q = np.array(cg.q, dtype=np.int64)
    return v, q


# ----------------------------------------------------------------------------------------
# Catmull-Clark subdivision of a closed quad mesh
# ----------------------------------------------------------------------------------------
def _catmull_clark(v: np.ndarray, q: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """One Catmull-Clark step of a closed, consistently oriented quad mesh.

    Returns ``(vertices (n + e + f, 3), quads (4 f, 4))``: new vertex points first
    (same order as ``v``), then edge points, then face points; orientation kept.
    """
    n, nf = len(v), len(q)
    he = np.stack([q, np.roll(q, -1, axis=1)], axis=-1).reshape(-1, 2)  # (4f, 2) half-edges
    key = np.sort(he, axis=1)
    edges, e_of_he = np.unique(key, axis=0, return_inverse=True)
    e_of_he = e_of_he.reshape(nf, 4)
    ne = len(edges)
    fp = v[q].mean(axis=1)  # (f, 3)
    # each edge has exactly two incident faces in a closed manifold
    e_face_sum = np.zeros((ne, 3))
    np.add.at(e_face_sum, e_of_he.ravel(), np.repeat(fp, 4, axis=0))
    e_count = np.bincount(e_of_he.ravel(), minlength=ne)
    if not np.all(e_count == 2):
        raise ValueError("Catmull-Clark needs a closed manifold quad mesh")
    ep = (v[edges[:, 0]] + v[edges[:, 1]] + e_face_sum) / 4.0
    # vertex points: (F + 2 R + (k - 3) P) / k with k the valence
    valence = np.bincount(edges.ravel(), minlength=n).astype(np.float64)
    f_sum = np.zeros((n, 3))
    np.add.at(f_sum, q.ravel(), np.repeat(fp, 4, axis=0))
    r_sum = np.zeros((n, 3))
    mid = 0.5 * (v[edges[:, 0]] + v[edges[:, 1]])
    np.add.at(r_sum, edges[:, 0], mid)
    np.add.at(r_sum, edges[:, 1], mid)
    k = valence[:, None]
    vp = (f_sum / k + 2.0 * r_sum / k + (k - 3.0) * v) / k
    new_v = np.concatenate([vp, ep, fp])
    e_idx = n + e_of_he  # (f, 4): edge point of edge (q[:, i], q[:, i+1])
    f_idx = n + ne + np.arange(nf)
    quads = []
    for i in range(4):
        quads.append(np.stack([q[:, i], e_idx[:, i], f_idx, e_idx[:, (i - 1) % 4]], axis=1))
    return new_v, np.concatenate(quads)


# ----------------------------------------------------------------------------------------
# Exact mirror symmetry
# ----------------------------------------------------------------------------------------
def _mirror_partners(v: np.ndarray, tol: float) -> np.ndarray:
    """``(n,) int64`` the vertex at the mirror image of each vertex (raises if none within tol)."""
    d, sym = cKDTree(v).query(v * _MIRROR)
    if d.max() > tol or not np.array_equal(sym[sym], np.arange(len(v))):
        raise AssertionError(f"cage is not mirror-symmetric (max mismatch {d.max():.3g})")
    return sym.astype(np.int64)


def mirror_faces(faces: np.ndarray, sym: np.ndarray) -> np.ndarray:
    """Mirror images ``(sym[a], sym[c], sym[b])`` of faces ``(m, 3)`` (orientation flipped)."""
    f = np.asarray(faces)
    return np.stack([sym[f[:, 0]], sym[f[:, 2]], sym[f[:, 1]]], axis=1)


def _symmetrize_positions(v: np.ndarray, sym: np.ndarray) -> np.ndarray:
    """Average each vertex with the mirror image of its partner: exactly symmetric result.

    For a pair ``(i, j)``, ``x_i' = (x_i - x_j) / 2`` and ``x_j' = (x_j - x_i) / 2``, which
    IEEE arithmetic makes exact negatives; midline vertices get ``x = 0`` exactly.
    """
    out = 0.5 * (v + v[sym] * _MIRROR)
    return out


def _triangulate_symmetric(v: np.ndarray, quads: np.ndarray, sym: np.ndarray) -> np.ndarray:
    """Split the quads on the ``x > 0`` side by their shorter diagonal and mirror them.

    Every quad must lie on one side of the plane (true after one subdivision of a cage
    whose faces do not straddle it); the result is exactly mirror-closed.
    """
    cx = v[quads].mean(axis=1)[:, 0]
    if np.any(np.abs(cx) < 1e-12):
        raise AssertionError("a quad straddles the mirror plane")
    pos = quads[cx > 0]
    a, b, c, d = pos.T
    diag_ac = np.linalg.norm(v[a] - v[c], axis=1)
    diag_bd = np.linalg.norm(v[b] - v[d], axis=1)
    use_ac = diag_ac <= diag_bd
    t1 = np.where(use_ac[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(use_ac[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    half = np.concatenate([t1, t2])
    faces = np.concatenate([half, mirror_faces(half, sym)])
    # the mirrored half must be exactly the quads on the x < 0 side
    neg = np.sort(quads[cx < 0], axis=1)
    mirrored = np.sort(sym[pos], axis=1)
    if len(neg) != len(pos) or not np.array_equal(np.unique(neg, axis=0), np.unique(mirrored, axis=0)):
        raise AssertionError("quad mesh is not mirror-closed")
    return faces


@functools.lru_cache(maxsize=8)
def _template_arrays(n_subdiv: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    if n_subdiv < 1:
        raise DfmError(f"synthetic template: n_subdiv must be >= 1 (got {n_subdiv})")
    v, q = _build_cage()
    for _ in range(n_subdiv):
        v, q = _catmull_clark(v, q)
    # orientation: outward normals (positive signed volume)
    if _signed_volume_quads(v, q) < 0:
        q = q[:, ::-1]
    scale = float(np.ptp(v, axis=0).max())
    sym = _mirror_partners(v, tol=1e-9 * scale)
    v = _symmetrize_positions(v, sym)
    f = _triangulate_symmetric(v, q, sym)
    for a in (v, f, sym):
        a.setflags(write=False)
    return v, f, sym


def _signed_volume_quads(v: np.ndarray, q: np.ndarray) -> float:
    return signed_volume(v, np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]]))


def generate_template(n_subdiv: int = 2) -> Tuple[Mesh, np.ndarray]:
    """The exactly mirror-symmetric template of the family.

    Args:
      n_subdiv: Catmull-Clark levels (>= 1): 714 vertices at 1, 2,850 at 2, 11,394 at 3.

    Returns:
      ``(mesh, sym)``: the template ``Mesh`` (vertices ``(n, 3) float64``, y up, about unit
      height, faces ``(m, 3) int64`` outward oriented) and ``sym (n,) int64``, the mirror
      partner of each vertex: ``vertices[sym] == vertices * (-1, 1, 1)`` exactly,
      ``sym[sym] == arange(n)``, and ``mirror_faces(faces, sym)`` is a permutation of
      ``faces`` (as oriented triangles).
    """
    v, f, sym = _template_arrays(int(n_subdiv))
    return Mesh(v, f, name=f"synthetic_template_s{int(n_subdiv)}"), sym.copy()


def template_landmarks(sym: np.ndarray, frac: float = 0.5, seed: int = 0) -> np.ndarray:
    """A mirror-closed subset of template vertices used as landmarks, ``(L,) int64`` sorted.

    ``frac`` of the mirror pairs (and midline vertices) are kept, both members of a pair
    together, so that ``sym[landmarks]`` is a permutation of ``landmarks``. Landmarks are
    never moved or removed when a sample is resampled.
    """
    sym = np.asarray(sym)
    reps = np.flatnonzero(np.arange(len(sym)) <= sym)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 7919]))
    k = int(round(float(frac) * len(reps)))
    chosen = reps[rng.permutation(len(reps))[:k]]
    return np.unique(np.concatenate([chosen, sym[chosen]])).astype(np.int64)
