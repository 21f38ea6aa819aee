"""Figures: cumulative error curves and colour-transfer renderings (matplotlib, PNG)."""

from __future__ import annotations

import os
from typing import Dict, Optional, Sequence

import numpy as np

from dfmjax.metrics import DEFAULT_THRESHOLDS, cumulative_curve

__all__ = ["plot_cumulative_curves", "vertex_colors", "plot_color_transfer"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str) -> None:
    from dfmjax.cache import atomic_write_bytes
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
