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

from dfmjax.cache import atomic_write_text
from dfmjax.errors import MeshError

__all__ = [
    "MAX_COORDINATE",
    "Mesh",
    "MeshError",
    "check_input_file",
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


# Coordinates beyond this overflow squared lengths / areas in float64 (1e154 squared is
# already inf); 1e100 leaves room for sums over millions of faces.
MAX_COORDINATE = 1e100
MIN_EXTENT = 1e-100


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


def _loose_faces(faces: np.ndarray, counts: sp.csr_matrix) -> int:
    """Faces none of whose three edges is shared with another face."""
    e = np.sort(np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1), axis=2)  # (m, 3, 2)
    per_edge = np.asarray(counts[e[..., 0].ravel(), e[..., 1].ravel()]).reshape(-1, 3)
    return int((per_edge == 1).all(axis=1).sum())


def vertex_fans(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """Number of separate fans of faces around each vertex, ``(n,) int64``.

    Two faces around a vertex ``v`` are in the same fan when a chain of faces
    around ``v``, consecutive ones sharing an edge at ``v``, joins them. A
    manifold vertex (interior or on a boundary) has one fan; a vertex where two
    bodies touch has two or more; an unused vertex has none.
    """
    f = np.asarray(faces, dtype=np.int64)
    m = len(f)
    corner_v = f.ravel()  # corner c = 3 * face + j sits at vertex f[face, j]
    nxt, prv = f[:, [1, 2, 0]].ravel(), f[:, [2, 0, 1]].ravel()
    # each corner touches two edges at its vertex; corners touching the same edge at the same
    # vertex (the wedge key v * n + x) are neighbours in their fan
    wedge = np.concatenate([corner_v * n_vertices + nxt, corner_v * n_vertices + prv])
    corners = np.tile(np.arange(3 * m), 2)
    order = np.argsort(wedge, kind="stable")
    same = wedge[order[1:]] == wedge[order[:-1]]
    a, b = corners[order[:-1]][same], corners[order[1:]][same]
    g = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(3 * m, 3 * m))
    n_comp, label = sp.csgraph.connected_components(g, directed=False)
    comp_vertex = np.zeros(n_comp, np.int64)
    comp_vertex[label] = corner_v  # every fan lies around one vertex
    return np.bincount(comp_vertex, minlength=n_vertices)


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

    Checks, in order: non-empty, finite coordinates of a usable magnitude
    (below :data:`MAX_COORDINATE`, whose squares must not overflow), face indices
    in range, no degenerate (zero-area or repeated-index) faces, not a triangle
    soup (faces that share no vertices, as in STL files), no non-manifold edge
    (shared by more than two faces), no non-manifold vertex (separate sheets of
    surface touching at one vertex), no isolated vertex. Several connected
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
    big = np.abs(v).max(axis=1)
    if big.max() > MAX_COORDINATE:
        i = int(np.argmax(big))
        raise MeshError(
            f"{where}: coordinates of magnitude up to {big[i]:.3g} (vertex {i}) overflow the area and Laplacian "
            f"computations in float64; rescale the mesh (every |coordinate| must stay below {MAX_COORDINATE:.0e})"
        )
    extent = float((v.max(axis=0) - v.min(axis=0)).max())
    if 0 < extent < MIN_EXTENT:
        raise MeshError(
            f"{where}: the mesh is {extent:.3g} units across: its face areas underflow in float64; rescale the mesh"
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
    loose = _loose_faces(f, counts)
    if len(f) > 1 and loose > len(f) // 2:
        raise MeshError(
            f"{where}: looks like a triangle soup: {loose} of {len(f)} faces share no edge with any other face "
            f"({connected_components(mesh)} pieces), as in STL files, where every face has its own vertices; merge "
            "coincident vertices first (e.g. trimesh.load(path, process=True).export('fixed.off'))"
        )
    if counts.nnz and counts.data.max() > 2:
        r, c = counts.nonzero()
        k = int(np.argmax(counts.data))
        raise MeshError(
            f"{where}: {int((counts.data > 2).sum())} non-manifold edges shared by more than two faces "
            f"(first: edge {int(r[k])}-{int(c[k])})"
        )
    fans = vertex_fans(f, len(v))
    if (fans > 1).any():
        i = int(np.argmax(fans > 1))
        raise MeshError(
            f"{where}: {int((fans > 1).sum())} non-manifold vertices, where separate pieces of surface touch at a "
            f"single vertex (first: vertex {i}, shared by {int(fans[i])} separate fans of faces); the maps would be "
            "meaningless: split such vertices or remove one of the pieces"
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


def _fast_block(lines, width: int, dtype) -> Optional[np.ndarray]:
    """``(len(lines), width)`` values when every line holds exactly ``width`` numbers, else None
    (the caller then parses line by line, for the exact message). Vectorised: a 200k-vertex
    file reads in a fraction of a second."""
    if not lines:
        return np.zeros((0, width), dtype)
    text = "\n".join(lines)
    b = np.frombuffer(text.encode(), np.uint8)
    ws = (b == 32) | (b == 9) | (b == 10) | (b == 13)
    start = ~ws & np.concatenate([[True], ws[:-1]])
    per_line = np.bincount(np.cumsum(b == 10)[start], minlength=len(lines))
    if len(per_line) != len(lines) or (per_line != width).any():
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # older numpy: a non-numeric token ends parsing early (size check)
            vals = np.fromstring(text, dtype=dtype, sep=" ")
    except ValueError:  # a non-numeric token
        return None
    return vals.reshape(-1, width) if vals.size == width * len(lines) else None


# the first bytes of binary files that are often renamed (or saved) by mistake as .off
_MAGIC = ((b"\x89PNG", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"), (b"PK\x03\x04", "a zip/npz archive"),
          (b"\x1f\x8b", "a gzip archive"), (b"GIF8", "a GIF image"), (b"%PDF", "a PDF document"))


def _off_text(path: str) -> str:
    """The text of an OFF file; :class:`MeshError` when it cannot be read or holds binary content
    (NUL or other control bytes, or mostly bytes that are not UTF-8 text: an image renamed ``.off``,
    a binary OFF). A few stray non-UTF-8 bytes (a Latin-1 comment) are kept as U+FFFD."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise MeshError(f"{path}: cannot be read ({e.strerror or e})") from None
    head = data[:4096]
    controls = sum(head.count(bytes([c])) for c in range(32) if c not in (9, 10, 11, 12, 13))
    text = data.decode("utf-8", errors="replace")
    if b"\0" in data or controls > max(2, len(head) // 100) or text.count("\ufffd") > max(2, len(text) // 100):
        kind = next((what for magic, what in _MAGIC if data.startswith(magic)), "")
        raise MeshError(f"{path}: not a text OFF file (binary content{': ' + kind if kind else ''}); give an ASCII "
                        "OFF mesh, or a PLY/OBJ file under its own extension")
    return text[1:] if text.startswith("\ufeff") else text  # a byte-order mark is not part of the header


def _read_off(path: str):
    """Parse an OFF file (triangles only) exactly as stored.

    The file must hold exactly the vertices and faces its header announces (extra
    lines after the faces mean a wrong header), every face line its whole index
    list, and it must end with a newline (a file cut inside its last face could
    otherwise read a shortened index as a valid one).
    """
    text = _off_text(path)
    lines = text.splitlines()
    lines = [ln.split("#", 1)[0].strip() for ln in lines] if "#" in text else [ln.strip() for ln in lines]
    tokens = [ln for ln in lines if ln]

    def bad(why):
        return MeshError(f"{path}: cannot be read as an OFF mesh ({why})")

    if not tokens:
        raise bad("no content")
    head = tokens[0].split()
    if head[0].upper() not in ("OFF", "COFF", "NOFF"):
        raise bad("missing OFF header")
    rest, body = head[1:], tokens[1:]
    if not rest:
        if not body:
            raise bad("no vertex/face counts after the header")
        rest, body = body[0].split(), body[1:]
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise bad(f"the counts line {' '.join(rest)!r} is not '<vertices> <faces> <edges>'") from None
    if nv < 0 or nf < 0:
        raise bad(f"negative counts in the header ({nv} vertices, {nf} faces)")
    if len(body) < nv + nf:
        raise bad(f"header announces {nv} vertices and {nf} faces, the file holds only {len(body)} lines of them: "
                  "it is cut short")
    if len(body) > nv + nf:
        raise bad(f"header announces {nv} vertices and {nf} faces, but {len(body) - nv - nf} more lines follow the "
                  "faces: the header's counts are wrong")
    if not text.rstrip(" \t").endswith(("\n", "\r")):
        raise bad("the file does not end with a newline after its last face: it looks cut short (re-export it; "
                  "if it is complete, add the final newline)")
    vertices = _fast_block(body[:nv], 3, np.float64)
    if vertices is None:  # colours after the coordinates, or a malformed line: line by line
        vert_rows = [ln.split() for ln in body[:nv]]
        short = [i for i, r in enumerate(vert_rows) if len(r) < 3]
        if short:
            raise bad(f"vertex {short[0]} has {len(vert_rows[short[0]])} of 3 coordinates")
        try:
            vertices = np.array([r[:3] for r in vert_rows], dtype=np.float64).reshape(nv, 3)
        except ValueError as e:
            raise bad(f"non-numeric coordinate ({e})") from None
    faces = _fast_block(body[nv:], 4, np.float64)
    if faces is not None and (faces[:, 0] == 3).all() and (faces == np.round(faces)).all():
        return vertices, faces[:, 1:].astype(np.int64)
    face_rows = [ln.split() for ln in body[nv:]]
    try:
        counts = np.array([r[0] for r in face_rows], dtype=np.int64)
    except ValueError as e:
        raise bad(f"non-integer vertex count of a face ({e})") from None
    if (counts != 3).any():
        i = int(np.argmax(counts != 3))
        raise bad(f"only triangle faces are supported (face {i} has {counts[i]} vertices)")
    short = [i for i, r in enumerate(face_rows) if len(r) < 4]
    if short:
        raise bad(f"face {short[0]} lists {len(face_rows[short[0]]) - 1} of 3 vertex indices: the file is cut short")
    try:
        faces = np.array([r[1:4] for r in face_rows], dtype=np.int64).reshape(nf, 3)
    except ValueError as e:
        raise bad(f"non-integer vertex index ({e})") from None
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


def check_input_file(path, what: str, extensions: str) -> str:
    """``path`` as a string once it names a non-empty file; else a :class:`MeshError` that
    says what it is instead (a folder, nothing, an empty file). ``what``: "mesh" or "point"."""
    path = os.fspath(path)
    if os.path.isdir(path):
        raise MeshError(f"{path}: is a folder, not a {what} file (give the path of a {extensions} file in it)")
    if not os.path.isfile(path):
        raise MeshError(f"{path}: no such {what} file")
    if os.path.getsize(path) == 0:
        raise MeshError(f"{path}: file is empty")
    return path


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
    path = check_input_file(path, "mesh", ".off/.ply/.obj")
    if path.lower().endswith(".off"):
        vertices, faces = _read_off(path)
    else:
        vertices, faces = _read_with_trimesh(path)
    if faces.size == 0 and (vertices.size or path.lower().endswith(".ply")):  # vertices only: a point cloud?
        n_points = len(vertices)
        if not n_points:  # trimesh's force="mesh" drops a PLY point cloud's vertices
            import trimesh

            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    n_points = len(getattr(trimesh.load(path, process=False), "vertices", ()))
            except Exception:  # unreadable: the message below
                n_points = 0
        if n_points:
            raise MeshError(f"{path}: has {n_points} vertices and no faces: a point cloud, not a triangle mesh (read "
                            "it with dfmjax.point_cloud.load_shape or load_points; dfmjax-match takes it as it is)")
    if vertices.size == 0 or faces.size == 0:
        raise MeshError(f"{path}: cannot be read as a triangle mesh (no vertices or faces found)")
    stem = os.path.splitext(os.path.basename(path))[0]
    mesh = Mesh(vertices, faces, name or stem)
    from dfmjax.orientation import orient_mesh  # consistent, outward winding; warns when it flips faces

    return orient_mesh(validate_mesh(mesh, path) if validate else mesh, path)


def save_off(path: str, mesh: Mesh) -> None:
    """Write a mesh as OFF, atomically (a temporary file renamed into place)."""
    lines = ["OFF", f"{mesh.n_vertices} {mesh.n_faces} 0"]
    lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.vertices]
    lines += [f"3 {a} {b} {c}" for a, b, c in mesh.faces]
    atomic_write_text(path, "\n".join(lines) + "\n")
