"""Figures: cumulative error curves and colour-transfer renderings (matplotlib, PNG); coloured PLY meshes."""

from __future__ import annotations

from typing import Dict, Optional, Sequence

import numpy as np

from dfmjax.cache import atomic_write_bytes
from dfmjax.metrics import DEFAULT_THRESHOLDS, cumulative_curve

__all__ = ["plot_cumulative_curves", "vertex_colors", "plot_color_transfer", "write_ply"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str) -> None:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def plot_cumulative_curves(
    curves: Dict[str, np.ndarray], path: str, title: str = "", thresholds: Optional[np.ndarray] = None
) -> str:
    """Plot cumulative geodesic-error curves (one per label) to a PNG.

    Args:
      curves: label -> per-landmark normalised errors (any shape; flattened).
      path: output PNG path (written atomically).
    """
    plt = _plt()
    t = DEFAULT_THRESHOLDS if thresholds is None else thresholds
    fig, ax = plt.subplots(figsize=(5, 4))
    for label, errs in curves.items():
        ax.plot(t, 100 * cumulative_curve(errs, t), label=f"{label} ({100 * np.mean(errs):.2f})")
    ax.set_xlabel("geodesic error (normalised by sqrt(area))")
    ax.set_ylabel("% correspondences")
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    if title:
        ax.set_title(title)
    _save(fig, path)
    plt.close(fig)
    return path


def vertex_colors(vertices: np.ndarray) -> np.ndarray:
    """RGB colours ``(n, 3)`` in [0, 1] from normalised coordinates (a smooth colouring)."""
    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(0), v.max(0)
    return np.clip((v - lo) / np.maximum(hi - lo, 1e-12), 0, 1)


def _draw(ax, mesh, colors, title, up_axis=1):
    v = mesh.vertices
    order = [0, 2, 1] if up_axis == 1 else [0, 1, 2]
    x, y, z = (v[:, i] for i in order)
    tri = mesh.faces
    if len(tri) == 0:  # a point cloud (dfmjax.point_cloud): its points
        ax.scatter(x, y, z, c=np.clip(colors, 0, 1), s=1.5, depthshade=False, linewidths=0)
    else:
        face_c = colors[tri].mean(axis=1)
        from mpl_toolkits.mplot3d.art3d import Poly3DCollection

        pc = Poly3DCollection(np.stack([x, y, z], 1)[tri], facecolors=face_c, edgecolors="none")
        ax.add_collection3d(pc)
    c = np.stack([x, y, z], 1)
    mid = (c.max(0) + c.min(0)) / 2
    r = (c.max(0) - c.min(0)).max() / 2
    ax.set_xlim(mid[0] - r, mid[0] + r)
    ax.set_ylim(mid[1] - r, mid[1] + r)
    ax.set_zlim(mid[2] - r, mid[2] + r)
    ax.view_init(elev=10, azim=-90)
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)


def plot_color_transfer(path: str, panels: Sequence[tuple], up_axis: int = 1, boundary=None) -> str:
    """Colour-transfer figure: each panel is ``(mesh, colors (n,3), title)``.

    A point map ``p2p_ab`` transfers colours from b to a as ``colors_b[p2p_ab]``,
    so corresponding points share a colour (the paper's Figure 1 style).
    """
    plt = _plt()
    fig = plt.figure(figsize=(3 * len(panels), 4))
    for i, (mesh, colors, title) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1, projection="3d")
        _draw(ax, mesh, colors, title, up_axis)
    _save(fig, path)
    plt.close(fig)
    return path


def write_ply(path: str, vertices: np.ndarray, faces: np.ndarray, colors: Optional[np.ndarray] = None,
              comment: str = "") -> str:
    """Write a triangle mesh as a binary little-endian PLY with per-vertex RGB colours (atomically).

    MeshLab, Blender, trimesh and Open3D read it (``vertex``: float x, y, z and uchar red, green,
    blue; ``face``: ``list uchar int vertex_indices``).

    Args:
      vertices: ``(n, 3)`` positions (written as float32).
      faces: ``(m, 3)`` 0-based vertex indices.
      colors: ``(n, 3)`` RGB, floats in [0, 1] (clipped) or uint8 in [0, 255]; None: no colour.
      comment: one header comment line (no newlines).
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"write_ply: vertices {v.shape} and faces {f.shape} must be (n, 3) and (m, 3)")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise ValueError("write_ply: face index out of range")
    vdt = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    props = ["property float x", "property float y", "property float z"]
    if colors is not None:
        c = np.asarray(colors)
        if c.shape != v.shape:
            raise ValueError(f"write_ply: colors {c.shape} must match vertices {v.shape}")
        if c.dtype != np.uint8:
            c = np.round(np.clip(np.asarray(c, np.float64), 0.0, 1.0) * 255).astype(np.uint8)
        vdt += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        props += ["property uchar red", "property uchar green", "property uchar blue"]
    vert = np.empty(len(v), dtype=vdt)
    vert["x"], vert["y"], vert["z"] = v[:, 0], v[:, 1], v[:, 2]
    if colors is not None:
        vert["red"], vert["green"], vert["blue"] = c[:, 0], c[:, 1], c[:, 2]
    face = np.empty(len(f), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face["n"], face["idx"] = 3, f
    header = ["ply", "format binary_little_endian 1.0"]
    header += [f"comment {comment}"] if comment and "\n" not in comment else []
    header += [f"element vertex {len(v)}", *props, f"element face {len(f)}",
               "property list uchar int vertex_indices", "end_header"]
    atomic_write_bytes(path, ("\n".join(header) + "\n").encode("ascii") + vert.tobytes() + face.tobytes())
    return path
