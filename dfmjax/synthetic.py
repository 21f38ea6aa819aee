"""The embedded default data: a generated family of bilaterally symmetric, articulated figures.

So that the project runs and tests with no download, this module builds a
small "humanoid" family in the same ``off + corres/*.vts + corres/*.sym.vts``
layout as the real data (FAUST_r, TOSCA), so that every tool treats it as it
treats real data.

The figure
    A stylised humanoid (torso, neck, head with a nose, two arms with flat
    hands, two legs with feet pointing forward), y up, z forward, x lateral,
    about unit height (feet at y ~ 0, top of the head at y ~ 1, like FAUST_r).
    It is built by hand: a quad control cage modelled by extruding faces of a
    box along a skeleton, Catmull-Clark subdivided ``n_subdiv`` times, each
    quad split into two triangles. The template is *exactly* mirror-symmetric
    about the plane ``x = 0``: its vertex set is mirror-closed (vertex ``i`` at
    ``(x, y, z)`` has a partner ``sym[i]`` at exactly ``(-x, y, z)``; vertices
    on the midline are their own partner), and every face ``(a, b, c)`` has the
    mirror face ``(sym[a], sym[c], sym[b])`` (orientation flipped, so that
    outward normals stay outward). Front/back and up/down are not symmetric
    (nose, feet, head vs legs), so the left-right reflection is the only
    intrinsic symmetry, as for a human.

A sample
    A near-isometric articulation of the template: every joint of a small
    skeleton (waist, neck, shoulders, elbows, wrists, hips, knees, ankles)
    rotates by a random angle (drawn independently on the left and on the
    right, so samples are *not* extrinsically symmetric, only the template is),
    applied by linear blend skinning with smooth weights; then a small global
    pose/scale jitter. Before articulation each sample is resampled on the
    template surface: a few random half-edge collapses (so vertex counts
    differ), random edge flips and tangential jitter of the non-landmark
    vertices (moved inside one of their triangles). Landmark vertices (a fixed,
    mirror-closed subset of template vertices) are never moved, collapsed or
    jittered, so the ground truth stays exact. Finally the vertices get their
    own random order (faces remapped, face order shuffled).

Ground truth
    Line ``i`` of every shape's ``corres/<name>.vts`` (1-based) is the vertex of
    template landmark ``i``; line ``i`` of ``corres/<name>.sym.vts`` is the vertex
    of its mirror image ``sym[landmark_i]``. So, for shapes A and B, the direct
    map pairs ``A.vts[i]`` with ``B.vts[i]``, the symmetric map ``A.vts[i]`` with
    ``B.sym.vts[i]`` and the self-symmetry of A ``A.vts[i]`` with
    ``A.sym.vts[i]``, exactly (not to the nearest vertex, as in FAUST_r).

On disk (:func:`write_family`)::

    <root>/
      family.json              # generator version, parameters, seed, names
      train.txt, test.txt      # the split, one shape name a line
      test_pairs.txt           # all ordered pairs of distinct test shapes
      template/template.off    # the symmetric template; template.sym.vts: 1-based mirror partners
      shapes/<name>.off
      shapes/corres/<name>.vts, <name>.sym.vts, sampleID.vts (template landmarks, 1-based)
"""

from __future__ import annotations

import functools
import json
import os
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from dfmjax.cache import atomic_write_text, cache_dir, content_key
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, save_off, validate_mesh

__all__ = [
    "GENERATOR_VERSION",
    "generate_template",
    "template_landmarks",
    "skinning_weights",
    "generate_shape",
    "write_family",
    "default_family_root",
    "mirror_faces",
]

#: Bumped whenever the generated geometry changes, so that cached families are rebuilt.
GENERATOR_VERSION = 1

_MIRROR = np.array([-1.0, 1.0, 1.0])

SeedLike = Union[int, Sequence[int], np.random.Generator, np.random.SeedSequence, np.ndarray]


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
    t = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    return float(np.einsum("ij,ij->i", v[t[:, 0]], np.cross(v[t[:, 1]], v[t[:, 2]])).sum() / 6.0)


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


# ----------------------------------------------------------------------------------------
# Skeleton and skinning weights
# ----------------------------------------------------------------------------------------
def _arm_point(t: float, side: float) -> np.ndarray:
    _, _, n = _frame_about_z(_ARM_ANGLE, side)
    return _SHOULDER * np.array([side, 1.0, 1.0]) + t * n


def _skeleton() -> List[dict]:
    """Bones: name, parent index, joint (head) and tail positions, capsule radius, side,
    mirror bone index, and rotation ranges ``[(axis, lo_deg, hi_deg), ...]`` about the joint.

    Ranges are stated for the left side (x > 0); a right-side bone draws its own angles from
    the same ranges and applies the mirrored rotation ``M R(axis, t) M = R(M axis, -t)``,
    so both sides have the same anatomy while their poses differ.
    """
    ex, ey, ez = np.eye(3)
    bones: List[dict] = []

    def add(name, parent, head, tail, radius, side, ranges):
        bones.append(dict(name=name, parent=parent, head=np.asarray(head, float), tail=np.asarray(tail, float),
                          radius=radius, side=side, ranges=ranges))
        return len(bones) - 1

    pelvis = add("pelvis", -1, (0, 0.47, 0), (0, 0.60, 0), 0.085, 0.0, [])
    spine = add("spine", pelvis, (0, 0.60, 0), (0, 0.79, 0), 0.09, 0.0,
                [(ex, -10, 20), (ey, -20, 20), (ez, -8, 8)])
    neck = add("neck", spine, (0, 0.80, 0), (0, 0.89, 0.006), 0.036, 0.0,
               [(ex, -15, 25), (ey, -35, 35), (ez, -15, 15)])
    add("head", neck, (0, 0.915, 0.008), (0, 0.985, 0), 0.06, 0.0, [(ex, -10, 10)])
    for side in (1.0, -1.0):
        s = np.array([side, 1.0, 1.0])
        sh, el, wr, tip = (_arm_point(t, side) for t in (0.0, 0.17, 0.29, 0.395))
        d_arm = (el - sh) / np.linalg.norm(el - sh)
        # "left" axes (the right side mirrors them when drawing poses)
        dl = d_arm * s
        bend = np.cross(dl, ez)  # bends the forearm forwards (+z)
        ua = add(f"upper_arm_{'l' if side > 0 else 'r'}", spine, sh, el, 0.04, side,
                 [(ez, -20, 35), (ex, -45, 45), (dl, -30, 30)])
        fa = add(f"forearm_{'l' if side > 0 else 'r'}", ua, el, wr, 0.031, side, [(bend, 0, 90)])
        add(f"hand_{'l' if side > 0 else 'r'}", fa, wr, tip, 0.022, side, [(bend, -30, 40), (ez, -20, 20)])
        hip = _HIP * s
        knee = np.array(_LEG[2][0]) * s
        ankle = np.array([_LEG[4][0][0], 0.045, 0.0]) * s
        toe = np.array(_FOOT[-1][0]) * s
        th = add(f"thigh_{'l' if side > 0 else 'r'}", pelvis, hip, knee, 0.05, side,
                 [(ex, -50, 20), (ez, -5, 25), (ey, -15, 15)])
        sn = add(f"shin_{'l' if side > 0 else 'r'}", th, knee, ankle, 0.038, side, [(ex, 0, 70)])
        add(f"foot_{'l' if side > 0 else 'r'}", sn, ankle, toe, 0.026, side, [(ex, -20, 25)])
    names = [b["name"] for b in bones]
    for b in bones:
        nm = b["name"]
        mirror = nm[:-1] + {"l": "r", "r": "l"}[nm[-1]] if nm[-2:] in ("_l", "_r") else nm
        b["mirror"] = names.index(mirror)
    return bones


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Distance of points ``(n, 3)`` to the segment a-b, and their (unclipped) position
    ``t`` along it (0 at a, 1 at b)."""
    ab = b - a
    t = (p - a) @ ab / (ab @ ab)
    return np.linalg.norm(p - (a + np.clip(t, 0.0, 1.0)[:, None] * ab), axis=1), t


def skinning_weights(mesh: Mesh, sym: np.ndarray, blend: float = 0.03, steps: int = 8) -> np.ndarray:
    """Smooth linear-blend-skinning weights of the template, ``(n, n_bones) float64``.

    Each vertex first goes to the bone whose capsule it is nearest to (distance to the bone
    segment minus the bone's radius) among the bones it lies alongside; the one-hot weights
    are then diffused over the surface by ``steps`` implicit heat steps
    ``(M + blend^2 / steps L) W' = M W`` (cotangent Laplacian), so the weights blend smoothly
    over about ``blend`` around each joint, decay fast away from it and never leak across a
    gap between limbs. Weights under 1e-3 are cut; rows sum to 1; weights are
    mirror-symmetric (``W[sym][:, mirror_bone] == W``).

    Args:
      mesh, sym: the template from :func:`generate_template` (the skeleton is placed for it).
      blend: width of the blending band around each joint, in template units.
      steps: number of implicit heat steps.
    """
    from dfmjax.spectral import cotangent_laplacian, lumped_mass

    bones = _skeleton()
    v = mesh.vertices
    d, t = zip(*(_segment_distance(v, b["head"], b["tail"]) for b in bones))
    d = np.stack(d, axis=1) - np.array([b["radius"] for b in bones])
    t = np.stack(t, axis=1)
    # a vertex goes to the nearest bone that it lies alongside (not beyond either end);
    # vertices beyond every bone's ends (finger tips, top of the head) to the nearest bone
    along = np.where((t > -0.15) & (t < 1.15), d, np.inf)
    best = np.where(np.isfinite(along).any(axis=1), np.argmin(along, axis=1), np.argmin(d, axis=1))
    w0 = np.zeros_like(d)
    w0[np.arange(len(v)), best] = 1.0
    L = cotangent_laplacian(v, mesh.faces)
    m = lumped_mass(v, mesh.faces)
    lu = sp.linalg.splu((sp.diags(m) + (blend**2 / steps) * L).tocsc())
    w = w0
    for _ in range(steps):  # backward-Euler steps of the heat flow: a Gaussian-like kernel
        w = lu.solve(m[:, None] * w)
    w = np.clip(w, 0.0, None)
    w[w < 1e-3] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    mirror = np.array([b["mirror"] for b in bones])
    w = 0.5 * (w + w[sym][:, mirror])
    return w


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def _pose_transforms(bones: List[dict], rng: np.random.Generator, amount: float) -> Tuple[np.ndarray, np.ndarray]:
    """Random joint rotations -> global affine transforms ``(A (B, 3, 3), t (B, 3))`` per bone."""
    B = len(bones)
    A = np.zeros((B, 3, 3))
    t = np.zeros((B, 3))
    for i, b in enumerate(bones):
        R = np.eye(3)
        for axis, lo, hi in b["ranges"]:
            ang = np.deg2rad(rng.uniform(lo, hi)) * amount
            if b["side"] < 0:
                axis, ang = axis * _MIRROR, -ang
            R = R @ _axis_angle(axis, ang)
        local_t = b["head"] - R @ b["head"]
        if b["parent"] < 0:
            A[i], t[i] = R, local_t
        else:
            p = b["parent"]
            A[i] = A[p] @ R
            t[i] = A[p] @ local_t + t[p]
    return A, t


_RIG_CACHE: Dict[str, np.ndarray] = {}


def _rig(mesh: Mesh, sym: np.ndarray) -> np.ndarray:
    """Skinning weights of a template, memoised by content (a few templates at most)."""
    key = content_key(mesh.vertices, mesh.faces, np.asarray(sym, dtype=np.int64))
    w = _RIG_CACHE.get(key)
    if w is None:
        if len(_RIG_CACHE) >= 8:
            _RIG_CACHE.clear()
        w = skinning_weights(mesh, np.asarray(sym, dtype=np.int64))
        w.setflags(write=False)
        _RIG_CACHE[key] = w
    return w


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


# ----------------------------------------------------------------------------------------
# Resampling on the template surface (landmarks untouched)
# ----------------------------------------------------------------------------------------
def _face_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)


def _min_angle(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Smallest interior angle (radians) of each face ``(m,)``."""
    out = np.full(len(f), np.pi)
    for i in range(3):
        a = v[f[:, (i + 1) % 3]] - v[f[:, i]]
        b = v[f[:, (i + 2) % 3]] - v[f[:, i]]
        c = np.einsum("ij,ij->i", a, b) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-300)
        out = np.minimum(out, np.arccos(np.clip(c, -1.0, 1.0)))
    return out


def _collapse_vertices(v: np.ndarray, f: np.ndarray, fixed: np.ndarray, rng: np.random.Generator, target: int,
                       min_angle: float, cos_normal: float, max_rounds: int = 30) -> Tuple[np.ndarray, np.ndarray]:
    """Remove about ``target`` free vertices by half-edge collapses (``x`` merged into its
    nearest neighbour ``y``, which stays in place), in vectorised rounds.

    Each round collapses a set of vertices at graph distance >= 4 from each other (each the
    largest random priority within its 3-ring), so the collapses touch disjoint regions and
    can be checked and applied at once. A collapse is kept when the link condition holds
    (``x`` and ``y`` share exactly two neighbours), the two vertices opposite the edge keep
    valence >= 4, ``y`` gets valence <= 9, and every changed face keeps its smallest angle
    above ``min_angle`` and its normal within ``acos(cos_normal)`` of the old one.

    Returns ``(faces (m', 3), removed (n,) bool)``; faces index the original vertex array.
    """
    f = np.array(f, dtype=np.int64)
    n = len(v)
    removed = np.zeros(n, dtype=bool)
    done = 0
    for _ in range(max_rounds):
        if done >= target:
            break
        he_from, he_to = f.ravel(), np.roll(f, -1, axis=1).ravel()
        he_opp, he_face = np.roll(f, -2, axis=1).ravel(), np.repeat(np.arange(len(f)), 3)
        deg = np.bincount(he_from, minlength=n)  # closed mesh: valence = incident faces
        length = np.linalg.norm(v[he_to] - v[he_from], axis=1)
        # y: the nearest neighbour of each vertex
        order = np.lexsort((length, he_from))
        first = np.ones(len(order), dtype=bool)
        first[1:] = he_from[order[1:]] != he_from[order[:-1]]
        nearest = np.full(n, -1)
        nearest[he_from[order[first]]] = he_to[order[first]]
        # an independent set of candidates: the largest priority within the 3-ring
        prio = rng.random(n)
        prio[fixed | removed | (deg == 0)] = -1.0
        ring_max = prio.copy()
        for _ in range(3):
            nxt = ring_max.copy()
            np.maximum.at(nxt, he_from, ring_max[he_to])
            ring_max = nxt
        x = np.flatnonzero((prio >= 0) & (prio >= ring_max))
        x = x[rng.permutation(len(x))][: max(0, target - done)]
        y = nearest[x]
        # the two faces on edge x-y and their opposite vertices
        key = he_from * n + he_to
        korder = np.argsort(key)
        ksorted = key[korder]

        def half_edge(a, b):
            pos = np.searchsorted(ksorted, a * n + b)
            return korder[np.minimum(pos, len(ksorted) - 1)]

        h_xy, h_yx = half_edge(x, y), half_edge(y, x)
        o1, o2 = he_opp[h_xy], he_opp[h_yx]
        f1, f2 = he_face[h_xy], he_face[h_yx]
        adj = sp.csr_matrix((np.ones(len(he_from)), (he_from, he_to)), shape=(n, n))
        common = np.asarray((adj[x].multiply(adj[y])).sum(axis=1)).ravel()
        ok = (common == 2) & (deg[o1] >= 5) & (deg[o2] >= 5) & (deg[x] + deg[y] - 4 <= 9)
        # geometry of the faces around x once x is replaced by y
        sel_of = np.full(n, -1)
        sel_of[x] = np.arange(len(x))
        inc = np.flatnonzero(sel_of[he_from] >= 0)  # half-edges leaving a selected x
        owner = sel_of[he_from[inc]]
        face = he_face[inc]
        keep = (face != f1[owner]) & (face != f2[owner])
        inc, owner, face = inc[keep], owner[keep], face[keep]
        old = f[face]
        new = np.where(old == x[owner][:, None], y[owner][:, None], old)
        good = (_min_angle(v, new) >= min_angle) & (
            np.einsum("ij,ij->i", _face_normals(v, new), _face_normals(v, old)) > cos_normal)
        bad_owner = np.bincount(owner[~good], minlength=len(x)) > 0
        ok &= ~bad_owner
        # apply
        chosen = np.flatnonzero(ok)
        apply = ok[owner]
        f[face[apply]] = new[apply]
        dead = np.zeros(len(f), dtype=bool)
        dead[f1[chosen]] = True
        dead[f2[chosen]] = True
        f = f[~dead]
        removed[x[chosen]] = True
        done += len(chosen)
        if len(chosen) == 0 and len(x) == 0:
            break
    return f, removed


def _resample(v: np.ndarray, f: np.ndarray, fixed: np.ndarray, rng: np.random.Generator,
              collapse_frac: float, flip_frac: float, jitter: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample a mesh on its own surface, never touching the ``fixed`` vertices.

    Returns ``(vertices (n', 3), faces (m', 3), kept (n',))`` with ``kept`` the original index
    of each remaining vertex (in increasing order).
    """
    min_angle, cos_normal = np.deg2rad(12.0), np.cos(np.deg2rad(25.0))
    n_collapse = int(round(rng.uniform(0.5, 1.0) * collapse_frac * len(v)))
    ff, removed = _collapse_vertices(v, f, fixed, rng, n_collapse, min_angle, cos_normal)
    kept = np.flatnonzero(~removed)
    new_of_old = np.full(len(v), -1, dtype=np.int64)
    new_of_old[kept] = np.arange(len(kept))
    vv, ff = v[kept], new_of_old[ff]
    if flip_frac > 0:
        ff = _flip_edges(vv, ff, rng, flip_frac, min_angle, cos_normal)
    if jitter > 0:
        vv = _jitter(vv, ff, fixed[kept], rng, jitter)
    return vv, ff, kept


def _flip_edges(v: np.ndarray, f: np.ndarray, rng: np.random.Generator, frac: float,
                min_angle: float, cos_normal: float, rounds: int = 4) -> np.ndarray:
    """Flip about ``frac`` of the edges of a closed manifold mesh, chosen at random among the
    flips that keep it valid: faces ``(a, b, c), (b, a, d) -> (c, a, d), (d, b, c)``.

    Each round flips an independent set of edges (no two share a face), vectorised: the new
    edge ``c-d`` must not exist, ``a`` and ``b`` keep valence >= 4, the new faces keep their
    smallest angle above ``min_angle`` (and above 0.6 of the old one) and stay within
    ``acos(cos_normal)`` of the old normals (so the surface barely changes).
    """
    f = np.array(f, dtype=np.int64)
    n, m = len(v), len(f)
    target = int(round(frac * 1.5 * m))
    flipped = 0
    for _ in range(rounds):
        if flipped >= target:
            break
        he_from = f.ravel()
        he_to = np.roll(f, -1, axis=1).ravel()
        he_opp = np.roll(f, -2, axis=1).ravel()
        he_face = np.repeat(np.arange(m), 3)
        key = np.minimum(he_from, he_to) * n + np.maximum(he_from, he_to)
        order = np.argsort(key, kind="stable")
        ks = key[order]
        # closed manifold: every edge key appears exactly twice
        h1, h2 = order[0::2], order[1::2]
        if not np.array_equal(ks[0::2], ks[1::2]):
            raise AssertionError("edge flips need a closed manifold mesh")
        ne = len(h1)
        prio = rng.random(ne)
        # an edge is a candidate when its priority is the largest among the edges of both faces
        edge_of_he = np.empty(3 * m, dtype=np.int64)
        edge_of_he[h1] = np.arange(ne)
        edge_of_he[h2] = np.arange(ne)
        face_best = prio[edge_of_he].reshape(m, 3).max(axis=1)
        cand = (prio >= face_best[he_face[h1]]) & (prio >= face_best[he_face[h2]])
        # make h1 the half-edge a -> b in f1 = (a, b, c), h2 the half-edge b -> a in f2 = (b, a, d)
        a, b, c = he_from[h1], he_to[h1], he_opp[h1]
        d = he_opp[h2]
        f1, f2 = he_face[h1], he_face[h2]
        valence = np.bincount(np.concatenate([he_from[h1], he_to[h1]]), minlength=n)
        existing = np.sort(ks[0::2])
        cd_key = np.minimum(c, d) * n + np.maximum(c, d)
        cand &= ~np.isin(cd_key, existing) & (c != d)
        idx = np.flatnonzero(cand)
        lose = np.bincount(np.concatenate([a[idx], b[idx]]), minlength=n)
        ok = (valence[a[idx]] - lose[a[idx]] >= 4) & (valence[b[idx]] - lose[b[idx]] >= 4)
        idx = idx[ok]
        # two flips creating the same new edge: drop both
        u, cnt = np.unique(cd_key[idx], return_counts=True)
        idx = idx[np.isin(cd_key[idx], u[cnt == 1])]
        new1 = np.stack([c[idx], a[idx], d[idx]], axis=1)
        new2 = np.stack([d[idx], b[idx], c[idx]], axis=1)
        old_n = _face_normals(v, f[f1[idx]]) + _face_normals(v, f[f2[idx]])
        old_n /= np.maximum(np.linalg.norm(old_n, axis=1, keepdims=True), 1e-300)
        n1, n2 = _face_normals(v, new1), _face_normals(v, new2)
        old_min = np.minimum(_min_angle(v, f[f1[idx]]), _min_angle(v, f[f2[idx]]))
        new_min = np.minimum(_min_angle(v, new1), _min_angle(v, new2))
        good = (new_min >= np.maximum(min_angle, 0.6 * old_min))
        good &= (np.einsum("ij,ij->i", n1, old_n) > cos_normal) & (np.einsum("ij,ij->i", n2, old_n) > cos_normal)
        good &= np.einsum("ij,ij->i", n1, n2) > cos_normal
        sel = rng.permutation(idx[good])[: max(0, target - flipped)]
        g = np.isin(idx, sel)
        f[f1[sel]] = new1[g]
        f[f2[sel]] = new2[g]
        flipped += len(sel)
    return f


def _jitter(v: np.ndarray, f: np.ndarray, fixed: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    """Move each free vertex towards a random point of a random incident face, by a random
    fraction in [0, amount] of the way, so it stays on the surface; moves that would fold or
    badly shrink a face are undone."""
    n = len(v)
    # a random incident face per vertex
    fid = np.repeat(np.arange(len(f)), 3)
    vid = f.ravel()
    order = rng.permutation(len(vid))
    pick = np.full(n, -1)
    pick[vid[order]] = fid[order]
    bary = rng.dirichlet(np.ones(3), size=n)
    target = np.einsum("nk,nkd->nd", bary, v[f[pick]])
    step = rng.uniform(0.0, amount, size=n)
    step[fixed] = 0.0
    new = v + step[:, None] * (target - v)
    n_old = _face_normals(v, f)
    a_old = _min_angle(v, f)
    for _ in range(5):
        bad = (np.einsum("ij,ij->i", _face_normals(new, f), n_old) < np.cos(np.deg2rad(20.0))) | (
            _min_angle(new, f) < np.minimum(np.deg2rad(10.0), 0.5 * a_old)
        )
        if not bad.any():
            break
        revert = np.unique(f[bad])
        new[revert] = v[revert]
    return new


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
    flip_frac: float = 0.06,
    jitter: float = 0.35,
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
      resample: resample the non-landmark vertices on the template surface: ``collapse_frac``
        of the vertices removed by half-edge collapses, ``flip_frac`` of the edges flipped,
        free vertices moved up to ``jitter`` of the way towards a random point of one of
        their faces. Off: the sample has the template's vertices and faces (re-ordered).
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
        v, f, kept = _resample(tmesh.vertices, tmesh.faces, fixed, r_res, collapse_frac, flip_frac, jitter)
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


# ----------------------------------------------------------------------------------------
# The family on disk
# ----------------------------------------------------------------------------------------
def default_family_root() -> str:
    """Where :func:`write_family` puts the default family: ``<cache>/synthetic/family_v<N>``."""
    return os.path.join(cache_dir(), "synthetic", f"family_v{GENERATOR_VERSION}")


def _family_files(names: Sequence[str]) -> List[str]:
    out = ["train.txt", "test.txt", "test_pairs.txt", os.path.join("template", "template.off"),
           os.path.join("template", "template.sym.vts"), os.path.join("shapes", "corres", "sampleID.vts")]
    for nm in names:
        out += [os.path.join("shapes", nm + ".off"), os.path.join("shapes", "corres", nm + ".vts"),
                os.path.join("shapes", "corres", nm + ".sym.vts")]
    return out


def _vts_text(idx0: np.ndarray) -> str:
    return "".join(f"{int(i) + 1}\n" for i in idx0)


def write_family(
    root: Optional[str] = None,
    n_train: int = 16,
    n_test: int = 8,
    seed: int = 0,
    n_subdiv: int = 2,
    prefix: str = "synth_",
    **shape_kwargs,
) -> str:
    """Write (or reuse) a synthetic family in the off + corres/*.vts + corres/*.sym.vts layout.

    Shape ``i`` (``<prefix><iii>``, the first ``n_train`` in ``train.txt``, the next ``n_test``
    in ``test.txt``) is ``generate_shape(template, SeedSequence([seed, i]), **shape_kwargs)``,
    so a family is a deterministic function of its parameters. ``test_pairs.txt`` lists all
    ordered pairs of distinct test shapes. Every file is written atomically and
    ``family.json`` (generator version, parameters, names) last; when ``root`` already holds
    the same family (complete) it is reused as is. A root holding a different or incomplete
    synthetic family is rewritten; a non-empty root that holds no ``family.json`` is refused
    (:class:`DfmError`), so user data is never overwritten.

    Args:
      root: the dataset root (default :func:`default_family_root`).
      n_train, n_test: shape counts.
      seed: the family's seed.
      n_subdiv: template subdivision level (:func:`generate_template`).
      prefix: shape name prefix.
      **shape_kwargs: passed to :func:`generate_shape` (``articulation``, ``resample``, ...).

    Returns:
      The absolute root path.
    """
    root = os.path.abspath(root or default_family_root())
    n_train, n_test = int(n_train), int(n_test)
    if n_train < 0 or n_test < 0 or n_train + n_test == 0:
        raise DfmError(f"write_family: need at least one shape (n_train={n_train}, n_test={n_test})")
    names = [f"{prefix}{i:03d}" for i in range(n_train + n_test)]
    params = dict(generator="dfmjax.synthetic", version=GENERATOR_VERSION, seed=int(seed), n_train=n_train,
                  n_test=n_test, n_subdiv=int(n_subdiv), prefix=prefix,
                  shape_kwargs={k: shape_kwargs[k] for k in sorted(shape_kwargs)})
    params = json.loads(json.dumps(params))  # normalise types (tuples, numpy scalars)
    meta_path = os.path.join(root, "family.json")
    old = None
    if os.path.isfile(meta_path):
        try:
            with open(meta_path) as fh:
                old = json.load(fh)
        except (OSError, ValueError):
            old = {}
        if (old.get("params") == params and old.get("complete")
                and all(os.path.isfile(os.path.join(root, p)) for p in _family_files(names))):
            return root
    elif os.path.isdir(root) and os.listdir(root):
        raise DfmError(f"{root}: not empty and holds no family.json; refusing to write a synthetic family there")
    if old and old.get("names"):
        for p in _family_files([n for n in old["names"] if n not in names]):
            if p.startswith("shapes") and os.path.isfile(os.path.join(root, p)):
                os.unlink(os.path.join(root, p))
    # claim the folder first (a concurrent writer of the same family then writes the same files)
    atomic_write_text(meta_path, json.dumps(dict(params=params, names=names, complete=False), indent=1) + "\n")
    template = generate_template(n_subdiv)
    tmesh, sym = template
    save_off(os.path.join(root, "template", "template.off"), tmesh)
    atomic_write_text(os.path.join(root, "template", "template.sym.vts"), _vts_text(sym))
    n_lm = None
    for i, nm in enumerate(names):
        mesh, lm, lm_sym = generate_shape(template, np.random.SeedSequence([int(seed), i]), name=nm, **shape_kwargs)
        validate_mesh(mesh, source=nm)
        n_lm = len(lm)
        save_off(os.path.join(root, "shapes", nm + ".off"), mesh)
        atomic_write_text(os.path.join(root, "shapes", "corres", nm + ".vts"), _vts_text(lm))
        atomic_write_text(os.path.join(root, "shapes", "corres", nm + ".sym.vts"), _vts_text(lm_sym))
    if shape_kwargs.get("resample", True):
        lm_t = template_landmarks(sym, shape_kwargs.get("landmark_frac", 0.5))
    else:
        lm_t = np.arange(tmesh.n_vertices)
    atomic_write_text(os.path.join(root, "shapes", "corres", "sampleID.vts"), _vts_text(lm_t))
    train, test = names[:n_train], names[n_train:]
    atomic_write_text(os.path.join(root, "train.txt"), "".join(n + "\n" for n in train))
    atomic_write_text(os.path.join(root, "test.txt"), "".join(n + "\n" for n in test))
    atomic_write_text(os.path.join(root, "test_pairs.txt"),
                      "".join(f"{a}\t{b}\n" for a in test for b in test if a != b))
    meta = dict(params=params, names=names, complete=True, train=train, test=test, n_landmarks=n_lm,
                n_template_vertices=tmesh.n_vertices)
    atomic_write_text(meta_path, json.dumps(meta, indent=1) + "\n")
    return root
