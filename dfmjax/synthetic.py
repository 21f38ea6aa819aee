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
      template/template.off    # the symmetric template (+ template.sym.txt, 0-based)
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
        boundary = [(x, y) for (x, y) in half if (y, x) not in half]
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
    neg = quads[cx < 0]
    if len(neg) != len(pos):
        raise AssertionError("quad mesh is not mirror-closed")
    return faces


@functools.lru_cache(maxsize=8)
def _template_arrays(n_subdiv: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    v, q = _build_cage()
    if n_subdiv < 1:
        raise ValueError(f"n_subdiv must be >= 1 (got {n_subdiv})")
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
      n_subdiv: Catmull-Clark levels (>= 1). 1: ~800 vertices, 2: ~3,200, 3: ~12,800.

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


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def skinning_weights(mesh: Mesh, sym: np.ndarray, blend: float = 0.035) -> np.ndarray:
    """Smooth linear-blend-skinning weights of the template, ``(n, n_bones) float64``.

    Each vertex first goes to the bone whose capsule it is nearest to (distance to the bone
    segment minus the bone's radius); the one-hot weights are then diffused over the
    surface by one implicit heat step ``(M + blend^2 L) W = M W0`` (cotangent Laplacian),
    so the weights blend smoothly over about ``blend`` around each joint and never leak
    across a gap between limbs. Rows sum to 1; weights are mirror-symmetric
    (``W[sym][:, mirror_bone] == W``).
    """
    from dfmjax.spectral import cotangent_laplacian, lumped_mass

    bones = _skeleton()
    v = mesh.vertices
    d = np.stack([_segment_distance(v, b["head"], b["tail"]) - b["radius"] for b in bones], axis=1)
    w0 = np.zeros_like(d)
    w0[np.arange(len(v)), np.argmin(d, axis=1)] = 1.0
    L = cotangent_laplacian(v, mesh.faces)
    m = lumped_mass(v, mesh.faces)
    A = (sp.diags(m) + blend**2 * L).tocsc()
    w = sp.linalg.splu(A).solve(m[:, None] * w0)
    w = np.clip(w, 0.0, None)
    w[w < 1e-4] = 0.0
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


@functools.lru_cache(maxsize=8)
def _rig_cached(key: str, v_bytes: bytes, f_bytes: bytes, n: int, m: int, sym_bytes: bytes):
    v = np.frombuffer(v_bytes, dtype=np.float64).reshape(n, 3)
    f = np.frombuffer(f_bytes, dtype=np.int64).reshape(m, 3)
    sym = np.frombuffer(sym_bytes, dtype=np.int64)
    w = skinning_weights(Mesh(v, f), sym)
    w.setflags(write=False)
    return w


def _rig(mesh: Mesh, sym: np.ndarray) -> np.ndarray:
    sym = np.ascontiguousarray(sym, dtype=np.int64)
    key = content_key(mesh.vertices, mesh.faces, sym)
    return _rig_cached(key, mesh.vertices.tobytes(), mesh.faces.tobytes(), mesh.n_vertices, mesh.n_faces,
                       sym.tobytes())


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


class _TriMesh:
    """A mutable triangle mesh for local edits (faces as lists, vertex -> face sets)."""

    def __init__(self, v: np.ndarray, f: np.ndarray):
        self.v = np.array(v, dtype=np.float64)
        self.f = [list(map(int, t)) for t in f]
        self.alive = [True] * len(self.f)
        self.vf: List[set] = [set() for _ in range(len(v))]
        for i, t in enumerate(self.f):
            for x in t:
                self.vf[x].add(i)
        self.removed = np.zeros(len(v), dtype=bool)

    def nbrs(self, x: int) -> set:
        return {y for fi in self.vf[x] for y in self.f[fi]} - {x}

    def _ok(self, faces_new: List[List[int]], normals_old: np.ndarray, min_angle: float, cos_normal: float) -> bool:
        fn = np.array(faces_new)
        if np.any(_min_angle(self.v, fn) < min_angle):
            return False
        return bool(np.all(np.einsum("ij,ij->i", _face_normals(self.v, fn), normals_old) > cos_normal))

    def collapse(self, x: int, y: int, min_angle: float, cos_normal: float) -> bool:
        """Half-edge collapse: remove vertex x, merging it into its neighbour y (y kept in place)."""
        shared = self.vf[x] & self.vf[y]
        if len(shared) != 2:
            return False
        opp = {z for fi in shared for z in self.f[fi]} - {x, y}
        nx, ny = self.nbrs(x), self.nbrs(y)
        if (nx & ny) != opp or len(opp) != 2:
            return False  # link condition
        if any(len(self.nbrs(o)) < 5 for o in opp) or len(nx | ny) - 2 > 9:
            return False
        changed = sorted(self.vf[x] - shared)
        new = [[y if z == x else z for z in self.f[fi]] for fi in changed]
        old_n = _face_normals(self.v, np.array([self.f[fi] for fi in changed]))
        if not self._ok(new, old_n, min_angle, cos_normal):
            return False
        for fi in shared:
            self.alive[fi] = False
            for z in self.f[fi]:
                self.vf[z].discard(fi)
        for fi, t in zip(changed, new):
            self.f[fi] = t
            self.vf[y].add(fi)
        self.vf[x] = set()
        self.removed[x] = True
        return True

    def flip(self, a: int, b: int, min_angle: float, cos_normal: float) -> bool:
        """Flip edge a-b (faces (a, b, c), (b, a, d) -> (c, a, d), (d, b, c))."""
        shared = list(self.vf[a] & self.vf[b])
        if len(shared) != 2:
            return False
        f1, f2 = shared
        t1 = self.f[f1]
        k = t1.index(a)
        if t1[(k + 1) % 3] != b:
            f1, f2 = f2, f1
            t1 = self.f[f1]
            k = t1.index(a)
        c = t1[(k + 2) % 3]
        d = ({*self.f[f2]} - {a, b}).pop()
        if d in self.nbrs(c) or len(self.nbrs(a)) < 5 or len(self.nbrs(b)) < 5:
            return False
        new = [[c, a, d], [d, b, c]]
        old_n = _face_normals(self.v, np.array([self.f[f1], self.f[f2]]))
        old_min = float(_min_angle(self.v, np.array([self.f[f1], self.f[f2]])).min())
        avg = old_n.sum(axis=0)
        avg = np.tile(avg / np.linalg.norm(avg), (2, 1))
        if not self._ok(new, avg, max(min_angle, 0.6 * old_min), cos_normal):
            return False
        n1 = _face_normals(self.v, np.array(new))
        if float(n1[0] @ n1[1]) < cos_normal:
            return False
        for fi, t in ((f1, new[0]), (f2, new[1])):
            for z in self.f[fi]:
                self.vf[z].discard(fi)
            self.f[fi] = t
            for z in t:
                self.vf[z].add(fi)
        return True

    def compact(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(vertices, faces, kept)``: kept ``(n',)`` old index of each remaining vertex."""
        kept = np.flatnonzero(~self.removed)
        new_of_old = np.full(len(self.v), -1, dtype=np.int64)
        new_of_old[kept] = np.arange(len(kept))
        f = np.array([t for t, al in zip(self.f, self.alive) if al], dtype=np.int64)
        return self.v[kept], new_of_old[f], kept


def _resample(v: np.ndarray, f: np.ndarray, fixed: np.ndarray, rng: np.random.Generator,
              collapse_frac: float, flip_frac: float, jitter: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample a mesh on its own surface, never touching the ``fixed`` vertices.

    Returns ``(vertices (n', 3), faces (m', 3), kept (n',))`` with ``kept`` the original index
    of each remaining vertex (in increasing order).
    """
    tm = _TriMesh(v, f)
    min_angle, cos_normal = np.deg2rad(12.0), np.cos(np.deg2rad(25.0))
    free = np.flatnonzero(~fixed)
    n_collapse = int(round(collapse_frac * len(v)))
    done = 0
    for x in rng.permutation(free):
        if done >= n_collapse:
            break
        if tm.removed[x]:
            continue
        nb = sorted(tm.nbrs(int(x)), key=lambda y: float(np.linalg.norm(tm.v[y] - tm.v[x])))
        for y in nb:
            if tm.collapse(int(x), int(y), min_angle, cos_normal):
                done += 1
                break
    if flip_frac > 0:
        edges = set()
        for t, al in zip(tm.f, tm.alive):
            if al:
                for i in range(3):
                    a, b = t[i], t[(i + 1) % 3]
                    edges.add((min(a, b), max(a, b)))
        edges = sorted(edges)
        pick = rng.permutation(len(edges))[: int(round(flip_frac * len(edges)))]
        for i in pick:
            tm.flip(*edges[i], min_angle, cos_normal)
    vv, ff, kept = tm.compact()
    if jitter > 0:
        vv = _jitter(vv, ff, fixed[kept], rng, jitter)
    return vv, ff, kept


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
def _rng(seed: SeedLike) -> np.random.Generator:
    """A numpy Generator from an int, a sequence of ints, a SeedSequence, a Generator or a JAX key."""
    if isinstance(seed, np.random.Generator):
        return seed
    if isinstance(seed, np.random.SeedSequence):
        return np.random.default_rng(seed)
    if isinstance(seed, (int, np.integer)):
        return np.random.default_rng(np.random.SeedSequence(int(seed)))
    try:  # a JAX PRNG key (typed or raw uint32 array)
        import jax

        if hasattr(seed, "dtype") and jax.dtypes.issubdtype(seed.dtype, jax.dtypes.prng_key):
            seed = jax.random.key_data(seed)
    except ImportError:  # pragma: no cover - jax is a dependency
        pass
    words = np.asarray(seed).astype(np.uint64).ravel()
    return np.random.default_rng(np.random.SeedSequence([int(x) for x in words]))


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
    rng = _rng(seed)
    # independent streams, so switching resampling off leaves the pose unchanged
    r_pose, r_glob, r_res, r_perm = (np.random.default_rng(s) for s in rng.bit_generator.seed_seq.spawn(4)) \
        if hasattr(rng.bit_generator, "seed_seq") else (rng, rng, rng, rng)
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
