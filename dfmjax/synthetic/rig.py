"""The family's articulation: a small skeleton, smooth mirror-symmetric skinning weights
on the template, and random joint rotations (linear blend skinning)."""

from __future__ import annotations

from typing import Dict, List, Tuple

import numpy as np
import scipy.sparse as sp

from dfmjax.cache import content_key
from dfmjax.mesh import Mesh
from dfmjax.spectral import cotangent_laplacian, lumped_mass
from dfmjax.synthetic.template import _ARM_ANGLE, _FOOT, _HIP, _LEG, _MIRROR, _SHOULDER, _frame_about_z

__all__ = ["skinning_weights"]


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
