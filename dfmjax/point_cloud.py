"""Point clouds: vertices without faces, loaded, prepared and matched like meshes.

A point cloud is a :class:`~dfmjax.mesh.Mesh` with zero faces (``faces`` of shape ``(0, 3)``),
so every caller that holds a mesh can hold one; :func:`is_point_cloud` tells them apart.

* **Loading** (:func:`load_points`, :func:`load_shape`): a vertices-only ``.ply``, an ``.xyz`` /
  ``.pts`` / ``.txt`` text file (one point a line, the first three numbers of each line are its
  coordinates; ``#`` comments) or an ``.npy`` array ``(n, 3)`` (``(n, >3)``: the first three
  columns). :func:`load_shape` reads a mesh with :func:`dfmjax.mesh.load_mesh` and a file
  without faces as a point cloud.
* **Eigenbasis** (:func:`point_cloud_basis`): a point-cloud Laplacian (:func:`point_cloud_laplacian`)
  at unit total area (its lumped mass sums to 1), its eigenvectors mass-orthonormal, the same
  sign convention as :mod:`dfmjax.spectral`, cached by content. The default is Sharp & Crane's
  robust construction (2020: the tufted-cover intrinsic Delaunay Laplacian of the union of every
  point's local Delaunay triangulation, ``robust_laplacian``) on neighbours filtered by the
  estimated normals, so that parts that nearly touch are not glued together;
  ``method="robust"`` is ``robust_laplacian.point_cloud_laplacian`` as it is. Repeated points
  share one row. The functional maps, ZoomOut, the WKS input and DiffusionNet's diffusion all
  use this one basis.
* **Orientation** (:func:`outward_normals`): a point cloud has no winding, and the network tells
  left from right (direct from symmetric maps) through the handedness of its tangent frames,
  ``X x Y = N``. The normals are estimated: PCA of each point's 6 nearest neighbours, made
  consistent by propagation along a minimum spanning tree of the 6-nearest-neighbour graph
  (Hoppe et al. 1992) whose edge costs ``1 - |n_i . n_j|`` are raised for neighbours that lie
  across the surface rather than along it (offsets along the normal: the two sides of a thin
  limb), and turned outward per connected piece by the divergence theorem
  (``sum n_i . (p_i - c) > 0``). On FAUST_r's 5k-vertex humans about 96.5% of the normals
  agree in sign with the mesh's own (hands, fingers and touching limbs are where they fail);
  the centroid rule (outward = away from the centroid) agrees on about 70% only.
* **Network inputs** (:func:`point_cloud_inputs`, DiffusionNet only): positions at unit area,
  centred; tangent frames from those normals; the least-squares gradient over the
  :data:`GRADIENT_NEIGHBOURS` nearest neighbours along the surface
  (:func:`dfmjax.features.operators.gradient_operator`);
  WKS from the point-cloud basis. A model trained on meshes runs on them as it is.
* **Matching** (:func:`prepare_point_cloud`, called by :meth:`dfmjax.inference.Matcher.prepare`):
  no axiomatic candidate (its orientation operator needs faces); the label-free energies see
  no edges and no triangles (``edge_stretch`` and ``orientation_flip`` are 0), the commutativity
  energy (which, with the orientation term, chooses and gives the confidence) needs only the basis.
"""

from __future__ import annotations

import os
import warnings
from typing import Dict, Optional

import numpy as np
import scipy.sparse as sp

from dfmjax.batching import _check_mesh_fits, bucket, pad_sizes
from dfmjax.cache import cached_arrays, content_key
from dfmjax.errors import DfmError, MeshError
from dfmjax.features import diffusionnet as dn
from dfmjax.features.operators import gradient_operator, knn_edges, tangent_frames
from dfmjax.map_energy import PairGeometry
from dfmjax.mesh import MAX_COORDINATE, MIN_EXTENT, Mesh, check_input_file, load_mesh
from dfmjax.model import shape_record
from dfmjax.spectral import Basis, arpack_start, canonical_k, check_basis_fits
from dfmjax.surface import farthest_point_sample

__all__ = [
    "POINT_EXTENSIONS",
    "GRADIENT_NEIGHBOURS",
    "is_point_cloud",
    "load_points",
    "load_shape",
    "validate_points",
    "outward_normals",
    "point_cloud_laplacian",
    "point_cloud_basis",
    "point_cloud_area",
    "point_cloud_inputs",
    "point_cloud_geometry",
    "prepare_point_cloud",
]

#: file extensions always read as point clouds (``.ply`` is one when it has no faces)
POINT_EXTENSIONS = (".xyz", ".pts", ".txt", ".npy")
#: neighbours of the point-cloud gradient operator (DiffusionNet's point-cloud mode uses 30;
#: a mesh's one-ring has about 6): chosen on generated shapes (docs/partial_and_point_clouds.md)
GRADIENT_NEIGHBOURS = 12
#: the Laplacian the matcher uses (:func:`point_cloud_laplacian`): ``"filtered"`` (FAUST_r's 5k
#: humans: far closer to the meshes' spectra) or ``"robust"`` (better on very coarse clouds: a
#: 700-point generated figure, where the filtered one fails; see docs/partial_and_point_clouds.md)
LAPLACIAN = "filtered"
#: neighbours of each point's PCA plane (the normals): chosen on FAUST_r training shapes
#: (tr_reg_000-079: 96.5% of the normals agree in sign with the meshes' at 6, 95.0% at 8)
NORMAL_NEIGHBOURS = 6
#: neighbours of each point's local triangulation (robust_laplacian's default is 30)
LAPLACIAN_NEIGHBOURS = 20
#: a neighbour whose outward normal is opposed to the point's (``n_i . n_j <= ANTI``: a hand
#: facing the thigh it rests on, the two sides of a thin part), or whose offset makes a larger
#: angle with the point's tangent plane than ``asin(ACROSS)`` (1: no such test), is across a
#: gap. Chosen on FAUST_r training shapes by how well the point-cloud basis spans the mesh's
#: (docs/partial_and_point_clouds.md)
ACROSS = 1.01
ANTI = 0.0
FACING = 0.3
MIN_POINTS = 10


def is_point_cloud(shape) -> bool:
    """Whether ``shape`` (a :class:`~dfmjax.mesh.Mesh`) is a point cloud: vertices, no faces."""
    return int(np.asarray(shape.faces).reshape(-1, 3).shape[0]) == 0


def faceless(vertices: np.ndarray, name: str = "points") -> Mesh:
    """A point cloud record: ``vertices (n, 3)`` and no faces."""
    return Mesh(np.asarray(vertices, np.float64), np.zeros((0, 3), np.int64), name)


# ----------------------------------------------------------------------------- loading


def _read_text_points(path: str) -> np.ndarray:
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise MeshError(f"{path}: cannot be read ({e.strerror or e})") from None
    if b"\0" in data[:4096]:
        raise MeshError(f"{path}: not a text point file (binary content); give x y z per line, or an .npy array")
    text = data.decode("utf-8", errors="replace")
    rows = []
    for i, line in enumerate(text.splitlines()):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        tok = line.split()
        if len(tok) < 3:
            raise MeshError(f"{path}: cannot be read as a point cloud (line {i + 1} has {len(tok)} of 3 coordinates)")
        try:
            rows.append([float(t) for t in tok[:3]])
        except ValueError:
            if not rows:  # a header line ("x y z") before the first point
                continue
            raise MeshError(f"{path}: cannot be read as a point cloud (line {i + 1}: non-numeric coordinate "
                            f"{line[:40]!r})") from None
    return np.asarray(rows, np.float64).reshape(-1, 3)


def _read_npy_points(path: str) -> np.ndarray:
    try:
        a = np.load(path, allow_pickle=False)
    except Exception as e:  # numpy raises ValueError / OSError / pickle errors on bad files
        raise MeshError(f"{path}: cannot be read as an .npy array ({type(e).__name__}: {e})") from None
    if not isinstance(a, np.ndarray) or a.ndim != 2 or a.shape[1] < 3 or not np.issubdtype(a.dtype, np.number):
        raise MeshError(f"{path}: an .npy point cloud must be a numeric (n, 3) array, got "
                        f"{getattr(a, 'shape', '?')} {getattr(a, 'dtype', '')}")
    return np.asarray(a[:, :3], np.float64)


def _read_ply(path: str):
    """``(vertices, faces)`` of a PLY file, faces ``(0, 3)`` when it has none."""
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tm = trimesh.load(path, process=False, maintain_order=True)
    except Exception as e:  # trimesh raises many types on malformed files
        raise MeshError(f"{path}: cannot be read as a PLY file ({type(e).__name__}: {e})") from None
    vertices = np.asarray(getattr(tm, "vertices", np.zeros((0, 3))), np.float64).reshape(-1, 3)
    faces = np.asarray(getattr(tm, "faces", np.zeros((0, 3))), np.int64).reshape(-1, 3)
    return vertices, faces


def validate_points(shape: Mesh, source: Optional[str] = None) -> Mesh:
    """Check a point cloud: ``(n, 3)``, at least :data:`MIN_POINTS` distinct points, finite
    coordinates of a usable magnitude (repeated points are allowed: they share one Laplacian row,
    :func:`point_cloud_basis`). Raises :class:`~dfmjax.errors.MeshError` naming the file; returns ``shape``."""
    where = source or shape.name
    v = shape.vertices
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise MeshError(f"{where}: point cloud has no points (or they are not (n, 3))")
    if len(v) < MIN_POINTS:
        raise MeshError(f"{where}: point cloud has {len(v)} points; at least {MIN_POINTS} are needed (and as "
                        "many as the eigenbasis has eigenpairs: see the matcher's basis size)")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(f"{where}: {int(bad.sum())} points have NaN/inf coordinates (first: point {int(np.argmax(bad))})")
    big = float(np.abs(v).max())
    if big > MAX_COORDINATE:
        raise MeshError(f"{where}: coordinates of magnitude up to {big:.3g} overflow the Laplacian in float64; "
                        "rescale the points")
    extent = float((v.max(axis=0) - v.min(axis=0)).max())
    if extent < MIN_EXTENT:
        raise MeshError(f"{where}: the points span {extent:.3g} units: rescale them (or they all coincide)")
    n_unique = len(np.unique(v, axis=0))
    if n_unique < MIN_POINTS:
        raise MeshError(f"{where}: point cloud has {n_unique} distinct points; at least {MIN_POINTS} are needed")
    return shape


def load_points(path: str, validate: bool = True, name: Optional[str] = None) -> Mesh:
    """Load a point cloud (``.ply`` without faces, ``.xyz``/``.pts``/``.txt``, ``.npy``) as a
    :class:`~dfmjax.mesh.Mesh` with zero faces, points in the file's order.

    A ``.ply`` that has faces is refused here (read it with :func:`load_shape` or
    :func:`dfmjax.mesh.load_mesh`)."""
    path = check_input_file(path, "point", ".ply/.xyz/.npy")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npy":
        v = _read_npy_points(path)
    elif ext == ".ply":
        v, f = _read_ply(path)
        if len(f):
            raise MeshError(f"{path}: has {len(f)} faces: it is a mesh (load it with load_shape or load_mesh)")
    elif ext in (".xyz", ".pts", ".txt"):
        v = _read_text_points(path)
    else:
        raise MeshError(f"{path}: unknown point-cloud format {ext!r} (expected .ply, .xyz, .pts, .txt or .npy)")
    if len(v) == 0:
        raise MeshError(f"{path}: no points found")
    shape = faceless(v, name or os.path.splitext(os.path.basename(path))[0])
    return validate_points(shape, path) if validate else shape


def load_shape(path: str, validate: bool = True, name: Optional[str] = None) -> Mesh:
    """A mesh (``.off``/``.obj``/``.ply`` with faces: :func:`dfmjax.mesh.load_mesh`) or a point cloud
    (a ``.ply`` without faces, ``.xyz``/``.pts``/``.txt``/``.npy``: :func:`load_points`)."""
    path = os.fspath(path)
    ext = os.path.splitext(path)[1].lower()
    if ext in POINT_EXTENSIONS:
        return load_points(path, validate, name)
    if ext == ".ply" and os.path.isfile(path) and os.path.getsize(path) > 0:
        v, f = _read_ply(path)
        if len(v) and not len(f):
            return load_points(path, validate, name)
    return load_mesh(path, validate, name)


# ----------------------------------------------------------------------------- normals


def _pca_normals(p: np.ndarray, k: int):
    from scipy.spatial import cKDTree

    k = int(min(k, len(p) - 1))
    _, idx = cKDTree(p).query(p, k=k + 1)
    nb = p[idx] - p[idx].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return np.ascontiguousarray(vecs[:, :, 0]), idx


def outward_normals(points: np.ndarray, k_pca: Optional[int] = None, k_tree: int = 6, across_cost: float = 3.0) -> np.ndarray:
    """Unit normals ``(n, 3) float64`` of a point cloud, consistent and outward (module docstring).

    Args:
      points: ``(n, 3)`` positions.
      k_pca: neighbours of each point's PCA plane (default :data:`NORMAL_NEIGHBOURS`).
      k_tree: neighbours in the graph the orientation propagates on.
      across_cost: the added cost of an edge per unit of its direction's component along the
        normals (0: Hoppe's plain ``1 - |n_i . n_j|``).
    """
    from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree

    p = np.asarray(points, np.float64)
    n = len(p)
    nrm, idx = _pca_normals(p, NORMAL_NEIGHBOURS if k_pca is None else int(k_pca))
    kk = int(min(k_tree, idx.shape[1] - 1))
    i = np.repeat(np.arange(n), kk)
    j = idx[:, 1:kk + 1].ravel()
    d = p[j] - p[i]
    d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-300
    across = 0.5 * (np.abs(np.einsum("ij,ij->i", d, nrm[i])) + np.abs(np.einsum("ij,ij->i", d, nrm[j])))
    w = 1.0 - np.abs(np.einsum("ij,ij->i", nrm[i], nrm[j])) + across_cost * across + 1e-9
    g = sp.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    g = g.maximum(g.T)
    tree = minimum_spanning_tree(g)
    tree = (tree + tree.T).tocsr()
    n_comp, label = connected_components(tree, directed=False)
    for c in range(n_comp):
        members = np.flatnonzero(label == c)
        order, pred = breadth_first_order(tree, int(members[0]), directed=False)
        for v in order[1:]:  # parents come before children in BFS order
            if nrm[v] @ nrm[pred[v]] < 0:
                nrm[v] = -nrm[v]
        # outward: the divergence theorem, sum over the piece of n . (p - c) = 3 * volume > 0
        if np.einsum("ij,ij->", nrm[members], p[members] - p[members].mean(0)) < 0:
            nrm[members] = -nrm[members]
    return nrm


# ----------------------------------------------------------------------------- basis


def _compatible(p: np.ndarray, normals: np.ndarray, i: np.ndarray, j: np.ndarray, across: float = None,
                anti: float = None, facing: float = None) -> np.ndarray:
    """``(e,) bool``: neighbour ``j`` lies along ``i``'s surface, not across a gap. Across a gap:
    the outward normals are opposed (``n_i . n_j < anti``) and ``j`` lies off ``i``'s tangent
    plane (``|d . n_i| / |d| > facing``, ``d = p_j - p_i``: a sheet facing this one, such as a
    hand resting on a thigh; a neighbour whose normal alone is flipped, a wrong estimate, lies
    in the plane and is kept), or ``j`` lies off the plane by more than ``across`` whatever the
    normals (1: no such test). Defaults: :data:`ACROSS`, :data:`ANTI`, :data:`FACING`."""
    across = ACROSS if across is None else across
    anti = ANTI if anti is None else anti
    facing = FACING if facing is None else facing
    d = p[j] - p[i]
    off = np.abs(np.einsum("ij,ij->i", d, normals[i])) / (np.linalg.norm(d, axis=1) + 1e-300)
    opposed = np.einsum("ij,ij->i", normals[i], normals[j]) < anti
    return (off < across) & ~(opposed & (off > facing))


def local_triangles(points: np.ndarray, normals: np.ndarray, k: int = LAPLACIAN_NEIGHBOURS) -> np.ndarray:
    """``(m, 3) int64``: every point's one-ring of the 2-D Delaunay triangulation of its ``k`` nearest
    neighbours that lie along its surface (:func:`_compatible`, with the oriented ``normals``),
    projected onto the PCA plane of the ``k`` (each triangle once per corner whose triangulation
    has it: a triangle soup)."""
    from scipy.spatial import Delaunay, QhullError, cKDTree

    p = np.asarray(points, np.float64)
    n = len(p)
    k = int(min(k, n - 1))
    _, idx = cKDTree(p).query(p, k=k + 1)
    nb = idx[:, 1:]
    ok = _compatible(p, normals, np.repeat(np.arange(n), k), nb.ravel()).reshape(n, k)
    frames = tangent_frames(_pca_normals(p, k)[0])  # the plane of all k neighbours, as robust_laplacian
    tris = []
    for i in range(n):
        ids = nb[i, ok[i]]
        if len(ids) < 3:
            ids = nb[i, :3]  # nothing along the surface: the nearest three, rather than a hole
        d = p[ids] - p[i]
        xy = np.vstack([[0.0, 0.0], np.stack([d @ frames[i, 0], d @ frames[i, 1]], 1)])
        try:
            t = Delaunay(xy).simplices
        except QhullError:  # all on one line
            continue
        t = t[(t == 0).any(axis=1)]
        tris.append(np.concatenate([[i], ids])[t])
    return np.concatenate(tris).astype(np.int64) if tris else np.zeros((0, 3), np.int64)


def point_cloud_laplacian(points: np.ndarray, method: str = "filtered", n_neighbors: Optional[int] = None):
    """``(L, mass)``: a point cloud's stiffness ``(n, n)`` CSR (PSD, rows summing to 0) and lumped
    mass ``(n,)``, at the points' own scale.

    ``method="robust"``: ``robust_laplacian.point_cloud_laplacian`` (Sharp & Crane 2020: the
    tufted-cover intrinsic Delaunay Laplacian of the union of every point's local Delaunay
    triangulation of its nearest neighbours). ``"filtered"`` (default): the same construction
    (``robust_laplacian.mesh_laplacian`` of the union, divided by 3 as that library does) with
    the neighbours filtered first (:func:`local_triangles`): a neighbour across a gap (the two
    sides of a thin part, a hand resting on a thigh) is dropped, so parts that nearly touch are
    not glued together (on FAUST_r's test shapes the low spectrum then matches the mesh's where
    the robust one does not: docs/partial_and_point_clouds.md). Parts that actually touch (closer
    than the point spacing) stay glued either way. ``n_neighbors``: default 30 (robust) and
    :data:`LAPLACIAN_NEIGHBOURS` (filtered)."""
    import robust_laplacian

    p = np.asarray(points, np.float64)
    if method == "robust":
        L, M = robust_laplacian.point_cloud_laplacian(p, n_neighbors=int(n_neighbors or 30))
    elif method == "filtered":
        faces = local_triangles(p, outward_normals(p), n_neighbors or LAPLACIAN_NEIGHBOURS)
        L, M = robust_laplacian.mesh_laplacian(p, faces)
        L, M = L / 3.0, M / 3.0
    else:
        raise ValueError(f"unknown point-cloud Laplacian {method!r}: expected 'filtered' or 'robust'")
    return sp.csr_matrix(L), np.asarray(M.diagonal(), np.float64)


def _basis_arrays(points: np.ndarray, k: int, method: str) -> Dict[str, np.ndarray]:
    import scipy.sparse.linalg as sla
    from threadpoolctl import threadpool_limits

    # repeated points (FAUST_r's meshes have a few) share one Laplacian row; each copy gets its
    # share of the mass and the same eigenvector entries, so the basis stays mass-orthonormal
    uniq, inv, counts = np.unique(np.asarray(points, np.float64), axis=0, return_inverse=True, return_counts=True)
    inv = np.asarray(inv).ravel()
    L, mass = point_cloud_laplacian(uniq, method)
    area = float(mass.sum())
    mass = mass / area  # unit area: the stiffness is scale-free, the eigenvalues scale with the area
    n = len(mass)
    with threadpool_limits(1):
        if k >= n - 1:
            s = 1 / np.sqrt(mass)
            evals, evecs = np.linalg.eigh(s[:, None] * L.toarray() * s[None, :])
            evals, evecs = evals[:k], evecs[:, :k] * s[:, None]
        else:
            k_solve = min(n - 2, k + max(4, k // 10))
            evals, evecs = sla.eigsh(L, k=k_solve, M=sp.diags(mass), sigma=-1e-2, which="LM", tol=1e-10,
                                     v0=arpack_start(n))
    order = np.argsort(evals)[:k]
    evals, evecs = np.maximum(evals[order], 0.0), evecs[:, order]
    evecs, mass = evecs[inv], (mass / counts)[inv]
    evecs = evecs / np.sqrt(np.einsum("ij,i,ij->j", evecs, mass, evecs))
    big = np.argmax(np.abs(evecs), axis=0)
    evecs = evecs * np.sign(evecs[big, np.arange(evecs.shape[1])])
    if not (np.isfinite(evals).all() and np.isfinite(evecs).all()):
        raise FloatingPointError("point-cloud eigensolver returned non-finite values")
    return {"evals": evals, "evecs": evecs, "mass": mass, "area": np.asarray(area)}


def _area_key(p: np.ndarray, method: str) -> str:
    return content_key(p, nn=LAPLACIAN_NEIGHBOURS, normals=NORMAL_NEIGHBOURS, method=method, across=ACROSS, anti=ANTI,
                       facing=FACING, kind="pc_area", v=1)


def _cached_basis(points: np.ndarray, k: int, use_cache: bool, method: str) -> Dict[str, np.ndarray]:
    p = np.ascontiguousarray(points, np.float64)
    kc = max(int(k), min(canonical_k(k), len(p) - 1))

    def compute():
        out = _basis_arrays(p, kc, method)
        cached_arrays("basis_point_cloud", _area_key(p, method), lambda: {"area": out["area"]}, use_cache)
        return out

    key = content_key(p, k=kc, nn=LAPLACIAN_NEIGHBOURS, normals=NORMAL_NEIGHBOURS, method=method, across=ACROSS,
                      anti=ANTI, facing=FACING, kind="pc_basis", v=1)
    return cached_arrays("basis_point_cloud", key, compute, use_cache)


def point_cloud_basis(points, k: int, use_cache: bool = True, method: Optional[str] = None):
    """The first ``k`` eigenpairs of a point-cloud Laplacian (:func:`point_cloud_laplacian`) at unit total area, a
    :class:`~dfmjax.spectral.Basis` (``mass`` sums to 1; eigenvectors mass-orthonormal), cached by
    content (a multiple of 64 of at least 128 pairs is computed once and truncated).
    ``points``: ``(n, 3)`` or a point-cloud :class:`~dfmjax.mesh.Mesh`; ``method``: default
    :data:`LAPLACIAN`."""
    shape = points if isinstance(points, Mesh) else faceless(points)
    check_basis_fits(shape, k)
    out = _cached_basis(shape.vertices, k, use_cache, method or LAPLACIAN)
    return Basis(out["evals"], out["evecs"], out["mass"]).truncate(int(k))


def point_cloud_area(points, use_cache: bool = True, method: Optional[str] = None) -> float:
    """The surface area of a point cloud: its Laplacian's total mass at the points' own scale
    (cached; computing the basis caches it too). ``points``: ``(n, 3)`` or a point-cloud Mesh."""
    p = np.ascontiguousarray(points.vertices if isinstance(points, Mesh) else points, np.float64)
    method = method or LAPLACIAN
    got = cached_arrays("basis_point_cloud", _area_key(p, method),
                        lambda: {"area": np.asarray(point_cloud_laplacian(np.unique(p, axis=0), method)[1].sum())},
                        use_cache)
    return float(got["area"])


# ----------------------------------------------------------------------------- network inputs


def point_cloud_operators(points_unit: np.ndarray, k_nn: int = GRADIENT_NEIGHBOURS,
                          use_cache: bool = True) -> Dict[str, np.ndarray]:
    """Outward normals, tangent frames and the kNN gradient operator of (unit-area) points, cached
    (neighbours across a gap left out, as for the Laplacian: :func:`_compatible`)."""
    p = np.ascontiguousarray(points_unit, np.float64)

    def compute():
        normals = outward_normals(p)
        frames = tangent_frames(normals)
        edges = knn_edges(p, k_nn)  # each point's k nearest, nearest first
        k = len(edges) // len(p)
        keep = _compatible(p, normals, edges[:, 0], edges[:, 1]).reshape(len(p), k)
        keep[keep.sum(1) < 3, :3] = True  # never fewer than three neighbours
        return {"normals": normals, "frames": frames, **gradient_operator(p, edges[keep.ravel()], frames)}

    return cached_arrays("dn_operators", content_key(p, kind="pc_outward_grad", k=int(k_nn), normals=NORMAL_NEIGHBOURS,
                                                      across=ACROSS, anti=ANTI, facing=FACING, v=2), compute, use_cache)


def unit_points(shape: Mesh, basis, use_cache: bool = True) -> np.ndarray:
    """The points scaled to unit area (the basis's) and centred at their mass-weighted centroid."""
    area = point_cloud_area(shape, use_cache)
    v = shape.vertices / np.sqrt(area)
    w = np.asarray(basis.mass)
    return v - (w[:, None] * v).sum(0) / w.sum()


def point_cloud_inputs(shape: Mesh, backbone_cfg, basis, use_cache: bool = True) -> Dict[str, np.ndarray]:
    """DiffusionNet's unpadded inputs of a point cloud (the keys of a mesh's, :mod:`dfmjax.features.diffusionnet`):
    unit-area centred positions, the basis's first ``k_eig`` pairs, WKS from them, the outward
    frames and the kNN gradient (:func:`point_cloud_operators`)."""
    if not isinstance(backbone_cfg, dn.DiffusionNetConfig):
        raise DfmError(f"{shape.name}: point clouds are matched with a DiffusionNet model (its point-cloud "
                       f"operators); this model's backbone is {type(backbone_cfg).__name__}")
    k = backbone_cfg.k_eig
    if basis.k < k:
        raise DfmError(f"{shape.name}: the basis has {basis.k} eigenpairs, the backbone needs k_eig={k}")
    xyz = unit_points(shape, basis, use_cache)
    op = point_cloud_operators(xyz, use_cache=use_cache)
    evals, evecs = np.asarray(basis.evals[:k]), np.asarray(basis.evecs[:, :k])
    wks = dn._wks_of(evals, evecs, backbone_cfg) if "wks" in backbone_cfg.input else None
    return dn._assemble(xyz, basis.mass, evals, evecs, op, wks, backbone_cfg)


def point_cloud_geometry(shape: Mesh, basis, k: int, use_cache: bool = True):
    """The :class:`~dfmjax.map_energy.PairGeometry` of a point cloud: unit-area positions, no edges
    (``edge_stretch`` is 0), the basis's mass and first ``k`` pairs."""
    xyz = unit_points(shape, basis, use_cache)
    mass = np.asarray(basis.mass, np.float64)
    normals = point_cloud_operators(xyz, use_cache=use_cache)["normals"] * mass[:, None]  # area-weighted
    fields = dict(xyz=xyz, edges=np.zeros((0, 2), np.int64), edge_len=np.zeros(0), mass=mass,
                  evecs=np.asarray(basis.evecs[:, :k], np.float64), evals=np.asarray(basis.evals[:k], np.float64),
                  faces=np.zeros((0, 3), np.int64), face_area=np.zeros(0), normals=normals)
    return PairGeometry(**{f: fields.get(f, np.zeros(0)) for f in PairGeometry._fields})


def prepare_point_cloud(matcher, shape: Mesh):
    """:meth:`dfmjax.inference.Matcher.prepare` for a point cloud: the fields of its
    :class:`~dfmjax.inference.PreparedShape` (a dict; the matcher builds the record), the same
    padded record and eigenbasis as a mesh's, from the point-cloud Laplacian and the estimated
    normals; no axiomatic candidate."""
    validate_points(shape)
    _check_mesh_fits(shape, matcher.model, matcher._k_basis)
    mod, n = matcher._mod, shape.n_vertices
    basis = point_cloud_basis(shape, matcher._k_basis, matcher.use_cache)
    inputs = point_cloud_inputs(shape, matcher._bcfg, basis, matcher.use_cache)
    sizes = pad_sizes(mod, [mod.sizes(inputs)], matcher.quantum)
    record = shape_record(mod.pad(inputs, sizes), basis.evecs, basis.evals, matcher.model.k)
    n_pad = bucket(n, matcher.quantum)

    def padded(a, width=None, dtype=np.float32):
        out = np.zeros((n_pad,) + (() if width is None else (width,)), dtype)
        out[:n] = a
        return out

    samples = None
    if matcher.refinement.n_samples:
        samples = np.resize(farthest_point_sample(shape.vertices, matcher.refinement.n_samples),
                            matcher.refinement.n_samples).astype(np.int32)
    geometry = None
    if matcher.candidates is not None:
        geometry = point_cloud_geometry(shape, basis, matcher.model.k, matcher.use_cache)
    return dict(name=shape.name, n=n, record=record, evecs=padded(basis.evecs, matcher._k_basis),
                evals=basis.evals.astype(np.float32), mask=padded(1.0), mass=padded(basis.mass), samples=samples,
                vertex_to_point=padded(inputs["vertex_to_point"], None, np.int32), xyz=padded(shape.vertices, 3),
                geometry=geometry, axiomatic=None, point_cloud=True)
