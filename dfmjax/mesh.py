"""Triangle meshes: an immutable record, loading, validation and scale normalisation.

Meshes are loaded through trimesh with ``process=False`` so that vertices are
never merged or reordered: ground-truth ``.vts`` files index vertices by their
position in the file.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from typing import Optional, Tuple

import numpy as np
import scipy.sparse as sp

from dfmjax.errors import MeshError

__all__ = [
    "Mesh",
    "MeshError",
    "load_mesh",
    "save_off",
    "validate_mesh",
    "face_areas",
    "vertex_areas",
    "total_area",
    "normalize_area",
    "vertex_normals",
    "face_normals",
    "signed_volume",
    "unique_edges",
    "edge_graph",
    "mean_edge_length",
]


@dataclasses.dataclass(frozen=True, eq=False)
class Mesh:
    """An immutable triangle mesh.

    Attributes:
      vertices: ``(n, 3) float64`` vertex positions.
      faces: ``(m, 3) int64`` vertex indices of each triangle (0-based).
      name: a short name (usually the file stem), used in messages and caches.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = "mesh"

    def __post_init__(self):
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def replace(self, **changes) -> "Mesh":
        """A copy with some fields replaced (the record itself never changes)."""
        return dataclasses.replace(self, **changes)

    def __repr__(self) -> str:
        return f"Mesh(name={self.name!r}, n_vertices={self.n_vertices}, n_faces={self.n_faces})"


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas, ``(m,) float64``."""
    v = np.asarray(vertices, dtype=np.float64)
    e1 = v[faces[:, 1]] - v[faces[:, 0]]
    e2 = v[faces[:, 2]] - v[faces[:, 0]]
    return 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)


def _arrays(mesh, faces):
    """``(vertices, faces)`` of a :class:`Mesh`, or of a vertex array and its faces."""
    if isinstance(mesh, Mesh):
        return mesh.vertices, mesh.faces
    if faces is None:
        raise TypeError("pass a Mesh, or a vertex array and its faces")
    return np.asarray(mesh, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def vertex_areas(mesh, faces: Optional[np.ndarray] = None) -> np.ndarray:
    """Lumped (barycentric) vertex areas, ``(n,) float64``: a third of each adjacent face.

    The one implementation in the library (the lumped mass matrix of
    :mod:`dfmjax.spectral`, the area weights of :mod:`dfmjax.perturb` and of
    :func:`normalize_area` all call it). ``mesh``: a :class:`Mesh`, or an
    ``(n, 3)`` vertex array with its ``faces``.
    """
    v, f = _arrays(mesh, faces)
    fa = face_areas(v, f) / 3.0
    return np.bincount(f.ravel(), weights=np.repeat(fa, 3), minlength=len(v))


def total_area(mesh: Mesh) -> float:
    """Total surface area of the mesh."""
    return float(face_areas(mesh.vertices, mesh.faces).sum())


def face_normals(mesh, faces: Optional[np.ndarray] = None, unit: bool = True) -> np.ndarray:
    """Face normals ``(m, 3) float64`` from the winding (right-hand rule); unit length, or
    twice the face area with ``unit=False``."""
    v, f = _arrays(mesh, faces)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return fn / np.maximum(np.linalg.norm(fn, axis=-1, keepdims=True), 1e-300) if unit else fn


def signed_volume(mesh, faces: Optional[np.ndarray] = None) -> float:
    """Signed enclosed volume (positive for a closed mesh wound outwards)."""
    v, f = _arrays(mesh, faces)
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def vertex_normals(mesh, faces: Optional[np.ndarray] = None, outward: bool = False) -> np.ndarray:
    """Area-weighted unit vertex normals, ``(n, 3) float64`` (the one implementation).

    ``outward=True`` flips them all when the signed volume is negative, so they point
    outwards on a closed mesh whatever its winding. ``mesh``: a :class:`Mesh`, or an
    ``(n, 3)`` vertex array with its ``faces``.
    """
    v, f = _arrays(mesh, faces)
    fn = face_normals(v, f, unit=False)  # length = 2 * area
    vn = np.zeros_like(v)
    for j in range(3):
        np.add.at(vn, f[:, j], fn)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    vn = vn / np.maximum(norm, 1e-30)
    return -vn if outward and signed_volume(v, f) < 0 else vn


def unique_edges(faces: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges ``(E, 2) int64`` (sorted pairs, sorted rows) and how many
    faces use each ``(E,) int64`` (2 inside a closed manifold, 1 on a boundary)."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    base = int(faces.max()) + 1
    keys, counts = np.unique(e[:, 0] * base + e[:, 1], return_counts=True)
    return np.stack([keys // base, keys % base], axis=1), counts


def edge_graph(mesh, faces: Optional[np.ndarray] = None, weighted: bool = True) -> sp.csr_matrix:
    """The symmetric ``(n, n)`` edge graph: entry ``(i, j)`` is the length of edge ``i-j``
    (1 with ``weighted=False``), each edge once. The one edge graph of the library (Dijkstra
    distances of :mod:`dfmjax.geodesic`, geodesic balls and adjacency of :mod:`dfmjax.perturb`
    and :mod:`dfmjax.remesh`)."""
    v, f = _arrays(mesh, faces)
    e, _ = unique_edges(f)
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1) if weighted else np.ones(len(e))
    g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(v), len(v)))
    return (g + g.T).tocsr()


def mean_edge_length(mesh, faces: Optional[np.ndarray] = None) -> float:
    """Mean length of the unique edges."""
    v, f = _arrays(mesh, faces)
    e, _ = unique_edges(f)
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


def normalize_area(mesh: Mesh, center: bool = True) -> Mesh:
    """Scale the mesh to unit total area (and centre it at its area-weighted centroid).

    FAUST_r shapes have area ~0.55 and TOSCA animals ~1e4-1e5; everything
    scale-dependent (grid sub-sampling steps, kernel radii) assumes unit area.
    """
    area = total_area(mesh)
    v = mesh.vertices
    if center:
        w = vertex_areas(mesh)
        v = v - (w[:, None] * v).sum(0) / w.sum()
    return mesh.replace(vertices=v / np.sqrt(area))


def _edge_face_counts(faces: np.ndarray, n_vertices: int) -> sp.csr_matrix:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.sort(e, axis=1)
    counts = sp.coo_matrix(
        (np.ones(len(e), dtype=np.int32), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices)
    ).tocsr()
    counts.sum_duplicates()
    return counts


def connected_components(mesh: Mesh) -> int:
    """Number of connected components of the vertex-face graph."""
    f = mesh.faces
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    g = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(mesh.n_vertices,) * 2)
    n, _ = sp.csgraph.connected_components(g, directed=False)
    return int(n)


def validate_mesh(mesh: Mesh, source: Optional[str] = None, area_tol: float = 1e-12) -> Mesh:
    """Check that a mesh can be used; raise :class:`MeshError` naming the problem.

    Checks, in order: non-empty, finite coordinates, face indices in range,
    no degenerate (zero-area or repeated-index) faces, no non-manifold edge
    (shared by more than two faces), no isolated vertex. Several connected
    components only warn.

    Args:
      mesh: the mesh.
      source: the file it came from, named in messages (defaults to ``mesh.name``).
      area_tol: faces with area below ``area_tol * mean_area`` count as degenerate.

    Returns:
      The same mesh, so that ``validate_mesh(load(...))`` chains.
    """
    where = source or mesh.name
    v, f = mesh.vertices, mesh.faces
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise MeshError(f"{where}: mesh has no vertices (or vertices are not (n, 3))")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise MeshError(f"{where}: mesh has no triangle faces")
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        raise MeshError(
            f"{where}: {int(bad.sum())} vertices have NaN/inf coordinates (first: vertex {int(np.argmax(bad))})"
        )
    if f.min() < 0 or f.max() >= len(v):
        raise MeshError(
            f"{where}: face indices out of range [0, {len(v) - 1}] (found {int(f.min())}..{int(f.max())})"
        )
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 2] == f[:, 0])
    areas = face_areas(v, f)
    degenerate = repeated | (areas <= area_tol * max(float(areas.mean()), 1e-300))
    if degenerate.any():
        raise MeshError(
            f"{where}: {int(degenerate.sum())} degenerate (zero-area) faces (first: face {int(np.argmax(degenerate))})"
        )
    counts = _edge_face_counts(f, len(v))
    if counts.nnz and counts.data.max() > 2:
        r, c = counts.nonzero()
        k = int(np.argmax(counts.data))
        raise MeshError(
            f"{where}: {int((counts.data > 2).sum())} non-manifold edges shared by more than two faces "
            f"(first: edge {int(r[k])}-{int(c[k])})"
        )
    used = np.zeros(len(v), dtype=bool)
    used[f.ravel()] = True
    if not used.all():
        raise MeshError(
            f"{where}: {int((~used).sum())} isolated vertices belong to no face (first: vertex {int(np.argmin(used))})"
        )
    n_comp = connected_components(mesh)
    if n_comp > 1:
        warnings.warn(f"{where}: mesh has {n_comp} connected components", stacklevel=2)
    return mesh


def _read_off(path: str):
    """Parse an OFF file (triangles only) exactly as stored."""
    try:
        with open(path, "r") as f:
            tokens = []
            for line in f:
                line = line.split("#", 1)[0].strip()
                if line:
                    tokens.append(line)
    except (OSError, UnicodeDecodeError) as e:
        raise MeshError(f"{path}: cannot be read ({e})") from None
    try:
        head = tokens[0].split()
        if head[0].upper() not in ("OFF", "COFF", "NOFF"):
            raise ValueError("missing OFF header")
        rest = head[1:]
        body = tokens[1:]
        if not rest:
            rest, body = body[0].split(), body[1:]
        nv, nf = int(rest[0]), int(rest[1])
        vert_rows = [ln.split()[:3] for ln in body[:nv]]
        vertices = np.array(vert_rows, dtype=np.float64).reshape(nv, 3)
        face_rows = [ln.split() for ln in body[nv : nv + nf]]
        if len(face_rows) != nf or len(vert_rows) != nv:
            raise ValueError(f"header announces {nv} vertices and {nf} faces, file is shorter")
        if any(int(r[0]) != 3 for r in face_rows):
            raise ValueError("only triangle faces are supported")
        faces = np.array([r[1:4] for r in face_rows], dtype=np.int64).reshape(nf, 3)
    except (ValueError, IndexError) as e:
        raise MeshError(f"{path}: cannot be read as an OFF mesh ({e})") from None
    return vertices, faces


def _read_with_trimesh(path: str):
    import trimesh

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            tm = trimesh.load(path, process=False, maintain_order=True, force="mesh")
    except Exception as e:  # trimesh raises many types on malformed files
        raise MeshError(f"{path}: cannot be read as a mesh ({type(e).__name__}: {e})") from None
    vertices = np.asarray(getattr(tm, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(tm, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    return vertices, faces


def load_mesh(path: str, validate: bool = True, name: Optional[str] = None) -> Mesh:
    """Load an OFF/PLY/OBJ triangle mesh without reordering or merging vertices.

    Args:
      path: mesh file.
      validate: run :func:`validate_mesh` (raises :class:`MeshError` on problems).
      name: record name (defaults to the file stem).

    Returns:
      A :class:`Mesh` whose vertex order is the file's; its faces are wound consistently and
      outward (:mod:`dfmjax.orientation`; a warning says when any were flipped).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise MeshError(f"{path}: no such mesh file")
    if os.path.getsize(path) == 0:
        raise MeshError(f"{path}: file is empty")
    if path.lower().endswith(".off"):
        vertices, faces = _read_off(path)
    else:
        vertices, faces = _read_with_trimesh(path)
    if vertices.size == 0 or faces.size == 0:
        raise MeshError(f"{path}: cannot be read as a triangle mesh (no vertices or faces found)")
    stem = os.path.splitext(os.path.basename(path))[0]
    mesh = Mesh(vertices, faces, name or stem)
    from dfmjax.orientation import orient_mesh  # consistent, outward winding; warns when it flips faces

    return orient_mesh(validate_mesh(mesh, path) if validate else mesh, path)


def save_off(path: str, mesh: Mesh) -> None:
    """Write a mesh as OFF, atomically (a temporary file renamed into place)."""
    from dfmjax.cache import atomic_write_text

    lines = ["OFF", f"{mesh.n_vertices} {mesh.n_faces} 0"]
    lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
    lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces]
    atomic_write_text(path, "\n".join(lines) + "\n")
