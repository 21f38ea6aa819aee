"""Per-vertex tangent frames and the spatial gradient operator (numpy/scipy, cached).

The DiffusionNet backbone needs, besides a Laplace-Beltrami eigenbasis, a
linear operator that takes a scalar per-vertex function ``f (n,)`` to its
tangent gradient at every vertex, expressed in a per-vertex orthonormal
tangent frame ``(X_i, Y_i)`` with ``X_i x Y_i = N_i`` (the outward normal).
Because the frame is right-handed with respect to the normal, the operator
carries the surface orientation: a mirror image of the shape (with its
triangles' orientation kept outward) yields frames of the opposite
handedness, which is what lets the network tell left from right.

The gradient at vertex ``i`` is the regularised least-squares fit of

    g_i . e_ij  ~=  f_j - f_i     for every neighbour ``j`` of ``i``,

where ``e_ij`` is the edge vector ``v_j - v_i`` projected into ``i``'s frame
(2D). Neighbours are the mesh's edge neighbours (or the k nearest neighbours
of a point cloud). The operator is returned in COO form, sorted by row:

* ``rows (e,) int32``, ``cols (e,) int32``: output vertex and input vertex;
* ``gx (e,) float32``, ``gy (e,) float32``: the X and Y components,

so ``grad_x f = segment_sum(gx * f[cols], rows)`` and likewise for ``y``.
"""

from __future__ import annotations

from typing import Dict, Tuple

import numpy as np
import scipy.sparse as sp

from dfmjax.cache import cached_arrays, content_key
from dfmjax.mesh import Mesh, vertex_normals

__all__ = [
    "tangent_frames",
    "mesh_edges",
    "knn_edges",
    "pointcloud_normals",
    "gradient_operator",
    "gradient_matrices",
    "mesh_operators",
    "pointcloud_operators",
]


def tangent_frames(normals: np.ndarray) -> np.ndarray:
    """Right-handed orthonormal frames ``(n, 3, 3) float64``: ``[:, 0]`` = X, ``[:, 1]`` = Y, ``[:, 2]`` = N.

    X is the projection of a fixed world axis onto the tangent plane (the x
    axis, or the y axis where the normal is nearly parallel to x), and
    ``Y = N x X``. The in-plane choice of X is arbitrary: everything the
    network computes from gradients is invariant to an in-plane rotation of the
    frame; only the handedness (from N) matters.

    Args:
      normals: ``(n, 3)`` unit normals.
    """
    nrm = np.asarray(normals, dtype=np.float64)
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-30)
    cand = np.zeros_like(nrm)
    use_y = np.abs(nrm[:, 0]) > 0.9
    cand[~use_y, 0] = 1.0
    cand[use_y, 1] = 1.0
    x = cand - np.sum(cand * nrm, axis=1, keepdims=True) * nrm
    x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-30)
    y = np.cross(nrm, x)
    return np.stack([x, y, nrm], axis=1)


def mesh_edges(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Unique directed edges ``(E, 2) int64`` (both directions of every mesh edge), sorted by source."""
    f = np.asarray(faces, dtype=np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices)).tocsr()
    a.sum_duplicates()
    a = a.tocoo()
    order = np.lexsort((a.col, a.row))
    return np.stack([a.row[order], a.col[order]], axis=1).astype(np.int64)


def knn_edges(points: np.ndarray, k: int) -> np.ndarray:
    """Directed edges from every point to its ``k`` nearest other points, ``(n*k, 2) int64``."""
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    k = int(min(k, len(p) - 1))
    _, idx = cKDTree(p).query(p, k=k + 1)
    src = np.repeat(np.arange(len(p)), k)
    dst = idx[:, 1:].reshape(-1)
    return np.stack([src, dst], axis=1).astype(np.int64)


def pointcloud_normals(points: np.ndarray, k: int = 30) -> np.ndarray:
    """PCA normals ``(n, 3)`` of a point cloud, oriented away from the centroid.

    Orientation by the centroid is a heuristic (right for roughly star-shaped
    clouds); meshes should use their face orientation instead.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    k = int(min(k, len(p) - 1))
    _, idx = cKDTree(p).query(p, k=k + 1)
    nb = p[idx] - p[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    nrm = vecs[:, :, 0]
    flip = np.sum(nrm * (p - p.mean(0)), axis=1) < 0
    nrm[flip] *= -1
    return nrm


def gradient_operator(
    vertices: np.ndarray, edges: np.ndarray, frames: np.ndarray, reg: float = 1e-4
) -> Dict[str, np.ndarray]:
    """The least-squares tangent gradient operator in COO form (sorted by row).

    Args:
      vertices: ``(n, 3)`` positions.
      edges: ``(E, 2)`` directed edges ``(i, j)``: ``j`` is a neighbour of ``i``.
      frames: ``(n, 3, 3)`` from :func:`tangent_frames`.
      reg: Tikhonov weight, relative to the mean diagonal of each vertex's
        normal matrix ``A_i^T A_i`` (scale-free).

    Returns:
      ``{"rows", "cols"}: (e,) int32`` and ``{"gx", "gy"}: (e,) float32`` with
      ``e = E + n`` (one diagonal entry per vertex).
    """
    v = np.asarray(vertices, dtype=np.float64)
    n = len(v)
    i, j = edges[:, 0], edges[:, 1]
    d = v[j] - v[i]
    ex = np.einsum("ed,ed->e", d, frames[i, 0])
    ey = np.einsum("ed,ed->e", d, frames[i, 1])
    axx = np.bincount(i, ex * ex, minlength=n)
    axy = np.bincount(i, ex * ey, minlength=n)
    ayy = np.bincount(i, ey * ey, minlength=n)
    lam = reg * 0.5 * (axx + ayy) + 1e-30
    axx, ayy = axx + lam, ayy + lam
    det = axx * ayy - axy * axy
    # inverse of [[axx, axy], [axy, ayy]] applied to (ex, ey) of each edge
    cx = (ayy[i] * ex - axy[i] * ey) / det[i]
    cy = (-axy[i] * ex + axx[i] * ey) / det[i]
    dx = -np.bincount(i, cx, minlength=n)
    dy = -np.bincount(i, cy, minlength=n)
    rows = np.concatenate([i, np.arange(n)])
    cols = np.concatenate([j, np.arange(n)])
    gx = np.concatenate([cx, dx])
    gy = np.concatenate([cy, dy])
    order = np.lexsort((cols, rows))
    return {
        "rows": rows[order].astype(np.int32),
        "cols": cols[order].astype(np.int32),
        "gx": gx[order].astype(np.float32),
        "gy": gy[order].astype(np.float32),
    }


def gradient_matrices(op: Dict[str, np.ndarray], n: int) -> Tuple[sp.csr_matrix, sp.csr_matrix]:
    """The operator as two scipy ``(n, n)`` CSR matrices ``(Gx, Gy)`` (for tests and numpy use)."""
    gx = sp.coo_matrix((op["gx"].astype(np.float64), (op["rows"], op["cols"])), shape=(n, n)).tocsr()
    gy = sp.coo_matrix((op["gy"].astype(np.float64), (op["rows"], op["cols"])), shape=(n, n)).tocsr()
    return gx, gy


def mesh_operators(mesh: Mesh, use_cache: bool = True) -> Dict[str, np.ndarray]:
    """Tangent frames and the gradient operator of a mesh (cached by content).

    Returns ``frames (n, 3, 3) float64`` and the COO operator of
    :func:`gradient_operator` (``rows, cols, gx, gy``).
    """

    def compute():
        frames = tangent_frames(vertex_normals(mesh))
        op = gradient_operator(mesh.vertices, mesh_edges(mesh.faces, mesh.n_vertices), frames)
        return {"frames": frames, **op}

    key = content_key(mesh.vertices, mesh.faces, kind="mesh_grad", v=1)
    return cached_arrays("dn_operators", key, compute, use_cache)


def pointcloud_operators(points: np.ndarray, k_nn: int = 30, use_cache: bool = True) -> Dict[str, np.ndarray]:
    """Point-cloud operators: PCA frames, a kNN gradient operator and the robust Laplacian's mass.

    Returns ``frames (n, 3, 3)``, ``rows, cols, gx, gy`` (as for meshes),
    and ``L`` as COO (``L_rows, L_cols, L_vals``) plus ``mass (n,)`` from
    ``robust_laplacian.point_cloud_laplacian`` (Sharp & Crane 2020).
    """

    def compute():
        import robust_laplacian

        p = np.asarray(points, dtype=np.float64)
        frames = tangent_frames(pointcloud_normals(p, k_nn))
        op = gradient_operator(p, knn_edges(p, k_nn), frames)
        L, M = robust_laplacian.point_cloud_laplacian(p)
        L = sp.coo_matrix(L)
        return {
            "frames": frames,
            **op,
            "L_rows": L.row.astype(np.int64),
            "L_cols": L.col.astype(np.int64),
            "L_vals": L.data.astype(np.float64),
            "mass": np.asarray(M.diagonal(), dtype=np.float64),
        }

    key = content_key(np.asarray(points, dtype=np.float64), kind="pc_grad", k=int(k_nn), v=1)
    return cached_arrays("dn_operators", key, compute, use_cache)
