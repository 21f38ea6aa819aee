"""SHREC'10-style perturbations of a mesh, carrying its ground-truth landmarks.

Every perturbation is a pure function of

* ``mesh``: a :class:`dfmjax.mesh.Mesh` (any scale; it is validated first),
* ``landmarks``: a mapping of names to ``(L,)`` integer arrays of 0-based vertex
  indices (e.g. ``{"direct": vts, "sym": sym_vts}``; each key may have its own L),
* ``seed``: a NumPy seed: an ``int``, a sequence of ints or a
  ``numpy.random.SeedSequence`` (a JAX key can be passed as
  ``np.asarray(jax.random.key_data(key))``). The perturbations are
  non-differentiated pre-processing, so they draw from a NumPy ``Generator``;
  the same (mesh, level, seed, parameters) always gives the same output, and the
  random draws do not depend on the level, so levels of one seed are nested
  (larger noise on the same noise field, larger holes around the same centres),
* ``level``: the strength, an int in 1..5,

and returns an immutable :class:`Perturbed` record: the new mesh (in the input's
scale and position), the carried landmarks (same keys), per-key ``kept`` masks,
a point map from the new mesh to the input, and a measured ``distortion``.

Landmarks whose vertex is removed (holes, micro-holes, the discs cut for a
topological shortcut, a piece cut off by a hole) are DROPPED, never guessed:
``kept[key]`` is an ``(L,) bool`` mask over the input rows and
``landmarks[key] == (carried landmarks of the kept rows)``, so row ``i`` of two
landmark files stays paired by selecting the same rows on the other shape
(``Perturbed.full_landmarks`` gives ``(L,)`` arrays with ``-1`` for dropped rows).

All parameters are expressed on the unit-area scale of the input (the mesh is
centred and scaled to total area 1 internally, then mapped back), so the same
level means the same strength on a FAUST human (area ~0.55) and on a TOSCA horse
(area ~7e4). ``distortion`` is measured on that scale: the mean two-sided
distance between the input and output surfaces (area-weighted over vertices and
face centroids of each surface, to the nearest point of the other surface; see
:func:`surface_deviation`), in units of ``sqrt(input area)``. It is extrinsic: a topological
shortcut changes geodesics a lot but the surface only a little.

Every output passes :func:`dfmjax.mesh.validate_mesh` (no degenerate faces, no
non-manifold edges, no isolated vertices); a perturbation that cannot produce a
valid mesh raises :class:`dfmjax.errors.DfmError` with the reason, so a caller
can reject that (shape, kind, level, seed) and move on. Hole-cutting also removes
"bow-tie" vertices (two hole rims touching at a vertex), so every hole rim is a
simple loop, and keeps as many connected components as the input had (the
largest ones): a part cut off by a hole is dropped with its landmarks.
"""

from __future__ import annotations

import dataclasses
import types
from typing import Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.spatial import cKDTree

from dfmjax.cache import cached_arrays, content_key
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, MeshError, connected_components, face_areas, validate_mesh

__all__ = [
    "KINDS",
    "LEVELS",
    "Perturbed",
    "perturb",
    "perturb_cached",
    "add_noise",
    "add_shot_noise",
    "cut_holes",
    "cut_micro_holes",
    "scale_locally",
    "resample",
    "add_shortcut",
    "boundary_edges",
    "boundary_loops",
    "euler_characteristic",
    "closest_points",
    "surface_deviation",
]

SeedLike = Union[int, Sequence[int], np.random.SeedSequence]

KINDS: Tuple[str, ...] = ("noise", "shot_noise", "holes", "micro_holes", "local_scale", "sampling", "topology")
LEVELS: Tuple[int, ...] = (1, 2, 3, 4, 5)

# Strength tables, indexed by level - 1 (unit-area scale; "edge" = mean edge length).
NOISE_SIGMA = (0.08, 0.15, 0.22, 0.3, 0.4)  # isotropic Gaussian sigma, x edge
SHOT_FRACTION = (0.002, 0.004, 0.007, 0.011, 0.016)  # fraction of vertices spiked
SHOT_AMPLITUDE = (3.0, 4.0, 5.0, 6.5, 8.0)  # spike height along the normal, x edge
HOLE_RADIUS = (0.03, 0.045, 0.06, 0.08, 0.10)  # geodesic radius of each hole
MICRO_FRACTION = (0.004, 0.008, 0.012, 0.018, 0.025)  # fraction of vertices removed as micro-holes
LOCAL_SCALE = (1.15, 1.3, 1.5, 1.75, 2.0)  # scale factor at the centre of the region
SAMPLING_REMOVED = (0.1, 0.2, 0.3, 0.4, 0.5)  # fraction of vertices removed by edge collapses
SHORTCUT_RADIUS = (0.015, 0.025, 0.035, 0.045, 0.055)  # geodesic radius of the two glued discs


# --------------------------------------------------------------------------- record


def _frozen(a: np.ndarray, dtype) -> np.ndarray:
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Perturbed:
    """The result of one perturbation (immutable).

    Attributes:
      mesh: the perturbed mesh, in the input's scale and position.
      landmarks: ``{key: (K_key,) int64}`` carried landmarks of the kept rows,
        0-based indices into ``mesh``'s vertices.
      kept: ``{key: (L_key,) bool}`` which input rows survived (``K_key = kept.sum()``).
      distortion: mean two-sided surface distance to the input, in units of
        ``sqrt(input area)`` (see :func:`surface_deviation`).
      p2p_to_input: ``(n_new,) int64`` point map from the perturbed mesh to the
        input mesh: for each new vertex the input vertex it came from (noise,
        holes, shortcut) or the input vertex nearest to it on the input surface
        (sampling).
      kind, level: what was done.
      params: the drawn/used parameters (centres, radii, sigma, ...), for logs.
    """

    mesh: Mesh
    landmarks: Mapping[str, np.ndarray]
    kept: Mapping[str, np.ndarray]
    distortion: float
    p2p_to_input: np.ndarray
    kind: str
    level: int
    params: Mapping[str, object]

    def __post_init__(self):
        object.__setattr__(
            self, "landmarks", types.MappingProxyType({k: _frozen(v, np.int64) for k, v in self.landmarks.items()})
        )
        object.__setattr__(self, "kept", types.MappingProxyType({k: _frozen(v, bool) for k, v in self.kept.items()}))
        object.__setattr__(self, "p2p_to_input", _frozen(self.p2p_to_input, np.int64))
        object.__setattr__(self, "params", types.MappingProxyType(dict(self.params)))
        object.__setattr__(self, "distortion", float(self.distortion))

    def full_landmarks(self, key: str, fill: int = -1) -> np.ndarray:
        """``(L,) int64``: carried landmark of every input row, ``fill`` where dropped."""
        out = np.full(self.kept[key].shape, fill, dtype=np.int64)
        out[self.kept[key]] = self.landmarks[key]
        return out

    def to_arrays(self) -> Dict[str, np.ndarray]:
        """A flat ``{name: array}`` form (for ``.npz`` files and :func:`dfmjax.cache.cached_arrays`)."""
        out = {
            "vertices": self.mesh.vertices,
            "faces": self.mesh.faces,
            "name": np.array(self.mesh.name),
            "distortion": np.array(self.distortion),
            "p2p_to_input": self.p2p_to_input,
            "kind": np.array(self.kind),
            "level": np.array(self.level),
        }
        for k in self.landmarks:
            out[f"landmarks/{k}"] = self.landmarks[k]
            out[f"kept/{k}"] = self.kept[k]
        for k, v in self.params.items():
            out[f"params/{k}"] = np.asarray(v)
        return out

    @staticmethod
    def from_arrays(arrays: Mapping[str, np.ndarray]) -> "Perturbed":
        """Inverse of :meth:`to_arrays` (parameters come back as arrays/0-d arrays)."""
        def sub(prefix):
            return {k[len(prefix):]: arrays[k] for k in arrays if k.startswith(prefix)}

        params = {k: (v.item() if np.ndim(v) == 0 else v) for k, v in sub("params/").items()}
        return Perturbed(
            Mesh(arrays["vertices"], arrays["faces"], str(arrays["name"])),
            sub("landmarks/"),
            sub("kept/"),
            float(arrays["distortion"]),
            arrays["p2p_to_input"],
            str(arrays["kind"]),
            int(arrays["level"]),
            params,
        )

    def __repr__(self) -> str:
        kept = {k: f"{int(v.sum())}/{v.size}" for k, v in self.kept.items()}
        return (
            f"Perturbed(kind={self.kind!r}, level={self.level}, mesh={self.mesh!r}, "
            f"kept={kept}, distortion={self.distortion:.4g})"
        )


# --------------------------------------------------------------------------- mesh helpers


def _undirected_edges(faces: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges ``(E, 2)`` (sorted pairs) and how many faces use each."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int64)
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    base = int(faces.max()) + 1
    keys, counts = np.unique(e[:, 0] * base + e[:, 1], return_counts=True)
    return np.stack([keys // base, keys % base], axis=1), counts


def boundary_edges(mesh: Mesh) -> np.ndarray:
    """Edges used by exactly one face, ``(b, 2) int64``, oriented as in that face.

    Hole rims are boundary edges; a closed mesh has none. Useful for plotting
    hole boundaries (``mesh.vertices[boundary_edges(mesh)]`` is ``(b, 2, 3)``).
    """
    f = np.asarray(mesh.faces, dtype=np.int64)
    if len(f) == 0:
        return np.zeros((0, 2), np.int64)
    half = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(half, axis=1)
    base = int(f.max()) + 1
    _, inv, counts = np.unique(key[:, 0] * base + key[:, 1], return_inverse=True, return_counts=True)
    return half[counts[inv.ravel()] == 1]


def boundary_loops(mesh: Mesh) -> List[np.ndarray]:
    """Boundary loops, each an ``(l,) int64`` vertex cycle following the faces' orientation.

    Raises:
      DfmError: if a vertex starts two boundary edges (a bow-tie) or the mesh is
        not consistently oriented along its boundary.
    """
    be = boundary_edges(mesh)
    if len(be) == 0:
        return []
    nxt: Dict[int, int] = {}
    for u, v in be.tolist():
        if u in nxt:
            raise DfmError(f"{mesh.name}: vertex {u} starts two boundary edges (non-manifold vertex)")
        nxt[u] = v
    loops = []
    seen = set()
    for start in nxt:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        cur = nxt[start]
        while cur != start:
            if cur in seen or cur not in nxt:
                raise DfmError(f"{mesh.name}: boundary is not a set of simple consistently oriented loops")
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def euler_characteristic(mesh: Mesh) -> int:
    """V - E + F (2 for a sphere; each handle subtracts 2, each hole 1)."""
    edges, _ = _undirected_edges(np.asarray(mesh.faces))
    return int(mesh.n_vertices - len(edges) + mesh.n_faces)


def _edge_graph(v: np.ndarray, f: np.ndarray) -> sp.csr_matrix:
    e, _ = _undirected_edges(f)
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    g = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(v), len(v)))
    return (g + g.T).tocsr()


def _adjacency(n: int, f: np.ndarray) -> sp.csr_matrix:
    e, _ = _undirected_edges(f)
    a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    return (a + a.T).tocsr()


def _mean_edge(v: np.ndarray, f: np.ndarray) -> float:
    e, _ = _undirected_edges(f)
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


def _normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals, flipped to point outwards on a closed mesh."""
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for j in range(3):
        np.add.at(vn, f[:, j], fn)
    vn /= np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-30)
    volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0
    return -vn if volume < 0 else vn


def _vertex_face_table(n: int, f: np.ndarray) -> np.ndarray:
    """``(n, max_valence)`` face ids around each vertex, padded with -1."""
    vid = f.ravel()
    fid = np.repeat(np.arange(len(f)), 3)
    order = np.argsort(vid, kind="stable")
    vid, fid = vid[order], fid[order]
    counts = np.bincount(vid, minlength=n)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(vid)) - start[vid]
    table = np.full((n, max(int(counts.max()), 1)), -1, dtype=np.int64)
    table[vid, slot] = fid
    return table


def _cross(x, y):
    """Cross product of ``(..., 3)`` arrays (np.cross is slow on tiny inputs)."""
    return np.stack(
        [
            x[..., 1] * y[..., 2] - x[..., 2] * y[..., 1],
            x[..., 2] * y[..., 0] - x[..., 0] * y[..., 2],
            x[..., 0] * y[..., 1] - x[..., 1] * y[..., 0],
        ],
        axis=-1,
    )


def _closest_on_triangles(p, a, b, c):
    """Closest point to ``p`` on triangles ``(a, b, c)``, all ``(k, 3)`` (Voronoi regions)."""

    def dot(x, y):
        return np.einsum("ij,ij->i", x, y)

    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = dot(ab, ap), dot(ac, ap)
    bp = p - b
    d3, d4 = dot(ab, bp), dot(ac, bp)
    cp = p - c
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in = np.where(denom != 0, vb / denom, 0.0)
        w_in = np.where(denom != 0, vc / denom, 0.0)
        out = a + ab * v_in[:, None] + ac * w_in[:, None]
        done = np.zeros(len(p), dtype=bool)

        def put(mask, value):
            nonlocal done
            m = mask & ~done
            out[m] = value[m]
            done |= m

        put((d1 <= 0) & (d2 <= 0), a)
        put((d3 >= 0) & (d4 <= d3), b)
        t = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t[:, None])
        put((d6 >= 0) & (d5 <= d6), c)
        t = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t[:, None])
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + (c - b) * t[:, None])
    return out


def _closest(v, f, q, chunk: int = 8192):
    """Exact nearest surface points of ``(v, f)`` to queries ``q``: (dist (Q,), point (Q,3), face (Q,)).

    A first answer from the triangles around the nearest vertex bounds the
    distance by ``U``; another triangle can only beat it if its centroid is
    within ``U + rho`` (``rho``: its radius about its centroid). Those come from
    nearest-centroid queries (ball queries where more may exist), in tiers of
    triangle size so that a few huge triangles (spikes) do not inflate every query.
    """
    q = np.asarray(q, dtype=np.float64)
    cen = v[f].mean(axis=1)
    rho = np.linalg.norm(v[f] - cen[:, None, :], axis=2).max(axis=1)
    # Tiers of triangles by size (each at most twice its smallest), so that the
    # search radius of each tier is set by its own largest triangle.
    edges = float(np.median(rho)) * 1.5 * 2.0 ** np.arange(0, 60)
    tier_of = np.searchsorted(edges, rho)
    tiers = []
    for t in np.unique(tier_of):
        sel = np.flatnonzero(tier_of == t)
        tiers.append((sel, cKDTree(cen[sel]), float(rho[sel].max())))
    table = _vertex_face_table(len(v), f)
    _, nearest_vertex = cKDTree(v).query(q)
    tiny = 1e-12 * max(float(np.ptp(v, axis=0).max()), 1e-300)
    dist = np.empty(len(q))
    point = np.empty((len(q), 3))
    face = np.empty(len(q), dtype=np.int64)
    for s in range(0, len(q), chunk):
        qq = q[s : s + chunk]
        ring = table[nearest_vertex[s : s + chunk]]
        rows = [np.repeat(np.arange(len(qq)), ring.shape[1])[ring.ravel() >= 0]]
        fids = [ring.ravel()[ring.ravel() >= 0]]
        tri = f[fids[0]]
        cp = _closest_on_triangles(qq[rows[0]], v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
        bound = np.full(len(qq), np.inf)
        np.minimum.at(bound, rows[0], np.linalg.norm(cp - qq[rows[0]], axis=1))
        # Queries already on the surface (distance 0 to a face around their nearest
        # vertex, e.g. unchanged parts of a cut mesh) need no further search.
        need = np.flatnonzero(bound > tiny)
        bound = bound * (1 + 1e-9) + tiny
        for sel, tree, rmax in tiers:
            if len(need) == 0:
                break
            k = min(32, len(sel))
            dk, ik = tree.query(qq[need], k=k, distance_upper_bound=float(bound[need].max() + rmax))
            dk, ik = dk.reshape(len(need), k), ik.reshape(len(need), k)
            found = ik < len(sel)
            r = np.repeat(need, k)[found.ravel()]
            fi = sel[ik[found]]
            more = need[dk[:, -1] <= bound[need] + rmax] if k < len(sel) else np.zeros(0, np.int64)
            if len(more):
                hits = tree.query_ball_point(qq[more], bound[more] + rmax, return_sorted=False)
                lens = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
                r = np.concatenate([r, np.repeat(more, lens)])
                fi = np.concatenate([fi, sel[np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])]])
            keep = np.linalg.norm(cen[fi] - qq[r], axis=1) <= bound[r] + rho[fi]
            rows.append(r[keep])
            fids.append(fi[keep])
        rows, fids = np.concatenate(rows), np.concatenate(fids)
        tri = f[fids]
        cp = _closest_on_triangles(qq[rows], v[tri[:, 0]], v[tri[:, 1]], v[tri[:, 2]])
        d = np.linalg.norm(cp - qq[rows], axis=1)
        order = np.lexsort((d, rows))  # by query, then distance
        first = order[np.r_[True, rows[order][1:] != rows[order][:-1]]]
        dist[s + rows[first]] = d[first]
        point[s + rows[first]] = cp[first]
        face[s + rows[first]] = fids[first]
    return dist, point, face


def closest_points(mesh: Mesh, points: np.ndarray):
    """Nearest points on ``mesh``'s surface to ``points`` ``(Q, 3)``.

    Returns:
      ``(dist (Q,) float64, nearest (Q, 3) float64, face (Q,) int64)``.
    """
    return _closest(mesh.vertices, mesh.faces, points)


def _nearest_corner(v, f, points, face):
    """For points lying on faces ``face``, the nearest of the face's three vertices."""
    tri = f[face]
    d = np.linalg.norm(v[tri] - points[:, None, :], axis=2)
    return tri[np.arange(len(face)), np.argmin(d, axis=1)]


def _samples(v, f):
    """Area-weighted sample points of a surface: vertices and face centroids, weights sum to 1."""
    fa = face_areas(v, f)
    va = np.bincount(f.ravel(), weights=np.repeat(fa / 3.0, 3), minlength=len(v))
    pts = np.concatenate([v, v[f].mean(axis=1)])
    w = np.concatenate([va, fa])
    return pts, w / w.sum()


def _deviation(va, fa, vb, fb) -> float:
    pa, wa = _samples(va, fa)
    pb, wb = _samples(vb, fb)
    dab, _, _ = _closest(vb, fb, pa)
    dba, _, _ = _closest(va, fa, pb)
    return float(0.5 * (np.sum(wa * dab) + np.sum(wb * dba)))


def surface_deviation(a: Mesh, b: Mesh) -> float:
    """Mean two-sided surface distance (a Chamfer distance) between ``a`` and ``b``, in their units.

    ``(E_a[d(x, b)] + E_b[d(y, a)]) / 2``: expectations area-weighted over each
    mesh's vertices and face centroids, ``d`` the exact distance to the nearest
    point of the other surface. (The mean, not the RMS: a few outlying points,
    e.g. a collapsed ear tip, must not dominate it.)
    """
    return _deviation(a.vertices, a.faces, b.vertices, b.faces)


# --------------------------------------------------------------------------- face removal


def _remove_faces(v, f, drop, n_components: int):
    """Drop faces, then bow-tie vertices and cut-off pieces; compact.

    Returns (v_new, f_new, old_index (n_new,)).
    """
    n = len(v)
    f = f[~drop]
    for _ in range(1000):
        if len(f) == 0:
            raise DfmError("removing the faces left an empty mesh")
        be = boundary_edges(Mesh(v, f))
        deg = np.bincount(be.ravel(), minlength=n)
        bow = deg > 2
        if not bow.any():
            break
        f = f[~bow[f].any(axis=1)]
    else:  # pragma: no cover - removal is finite
        raise DfmError("could not remove non-manifold vertices")
    # Keep the largest n_components components (by face count).
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    g = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, lab = csgraph.connected_components(g, directed=False)
    flab = lab[f[:, 0]]
    ids, sizes = np.unique(flab, return_counts=True)
    keep_ids = ids[np.argsort(-sizes, kind="stable")[:n_components]]
    f = f[np.isin(flab, keep_ids)]
    used = np.zeros(n, dtype=bool)
    used[f.ravel()] = True
    old = np.flatnonzero(used)
    new_of_old = np.full(n, -1, dtype=np.int64)
    new_of_old[old] = np.arange(len(old))
    return v[old], new_of_old[f], old


# --------------------------------------------------------------------------- plumbing


def _check_inputs(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int) -> Dict[str, np.ndarray]:
    if not isinstance(mesh, Mesh):
        raise DfmError(f"expected a dfmjax.mesh.Mesh, got {type(mesh).__name__}")
    validate_mesh(mesh)
    if isinstance(level, bool) or not isinstance(level, (int, np.integer)) or int(level) not in LEVELS:
        raise DfmError(f"perturbation level must be an integer in 1..5, got {level!r}")
    out = {}
    for key, lm in landmarks.items():
        a = np.asarray(lm)
        if a.ndim != 1 or not np.issubdtype(a.dtype, np.integer):
            raise DfmError(f"{mesh.name}: landmarks {key!r} must be a 1-D integer array, got {a.dtype} {a.shape}")
        if a.size and (a.min() < 0 or a.max() >= mesh.n_vertices):
            raise DfmError(
                f"{mesh.name}: landmarks {key!r} index vertices {int(a.min())}..{int(a.max())}, "
                f"outside 0..{mesh.n_vertices - 1} (0-based indices expected)"
            )
        out[key] = a.astype(np.int64)
    return out


@dataclasses.dataclass(frozen=True)
class _Frame:
    """Unit-area frame of the input: unit = (x - centre) / scale."""

    centre: np.ndarray
    scale: float

    @staticmethod
    def of(mesh: Mesh) -> "_Frame":
        fa = face_areas(mesh.vertices, mesh.faces)
        va = np.bincount(mesh.faces.ravel(), weights=np.repeat(fa / 3.0, 3), minlength=mesh.n_vertices)
        centre = (va[:, None] * mesh.vertices).sum(0) / va.sum()
        return _Frame(centre, float(np.sqrt(fa.sum())))

    def to_unit(self, v):
        return (v - self.centre) / self.scale

    def from_unit(self, v):
        return v * self.scale + self.centre


def _finish(kind, level, mesh, frame, v_unit, f_unit, v_new, f_new, p2p, landmarks, carried, params) -> Perturbed:
    """Validate, carry landmarks, measure distortion and build the record.

    ``carried``: None when every new vertex is an input vertex (``p2p`` is then
    injective and defines the carrying), else ``{key: (L,) new indices}``.
    """
    name = f"{mesh.name}~{kind}{level}"
    if carried is None and v_new is not v_unit and np.array_equal(v_new, v_unit[p2p]):
        out = Mesh(mesh.vertices[p2p], f_new, name)  # kept vertices: bit-exact input coordinates
    else:
        out = Mesh(frame.from_unit(v_new), f_new, name)
    try:
        validate_mesh(out)
    except MeshError as e:
        raise DfmError(f"{kind} level {level} on {mesh.name}: produced an invalid mesh ({e})") from None
    lms, kept = {}, {}
    if carried is None:
        new_of_old = np.full(mesh.n_vertices, -1, dtype=np.int64)
        new_of_old[p2p] = np.arange(len(p2p))
        for key, lm in landmarks.items():
            idx = new_of_old[lm]
            kept[key] = idx >= 0
            lms[key] = idx[kept[key]]
    else:
        for key, lm in landmarks.items():
            kept[key] = np.ones(lm.shape, dtype=bool)
            lms[key] = carried[key]
    distortion = _deviation(v_unit, f_unit, v_new, f_new)
    return Perturbed(out, lms, kept, distortion, p2p, kind, int(level), params)


def _rng(seed: SeedLike) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        raise DfmError(
            "pass a seed (int, sequence of ints or SeedSequence), not a Generator: outputs must be reproducible"
        )
    try:
        return np.random.default_rng(seed)
    except (TypeError, ValueError) as e:
        raise DfmError(f"invalid perturbation seed {seed!r}: {e}") from None


def _prepare(mesh, landmarks, level, seed):
    lms = _check_inputs(mesh, landmarks, level)
    frame = _Frame.of(mesh)
    v = frame.to_unit(mesh.vertices)
    f = np.asarray(mesh.faces, dtype=np.int64)
    return lms, frame, v, f, _rng(seed)


# --------------------------------------------------------------------------- perturbations


def add_noise(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
              sigma: Optional[float] = None) -> Perturbed:
    """Isotropic Gaussian noise on every vertex coordinate.

    ``sigma = NOISE_SIGMA[level - 1]`` mean edge lengths (unit-area scale) unless
    given. Vertices and faces keep their indices, so landmarks are unchanged.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    z = rng.standard_normal(v.shape)
    s = (NOISE_SIGMA[level - 1] if sigma is None else float(sigma)) * _mean_edge(v, f)
    vn = v + s * z
    p2p = np.arange(len(v))
    return _finish("noise", level, mesh, frame, v, f, vn, f, p2p, lms, None, {"sigma_unit": s})


def add_shot_noise(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
                   fraction: Optional[float] = None, amplitude: Optional[float] = None) -> Perturbed:
    """A few large spikes: random vertices pushed outwards along their normals.

    ``round(fraction * n)`` vertices (at least 1; ``SHOT_FRACTION``), each moved
    by ``amplitude * U(0.5, 1.5)`` mean edge lengths (``SHOT_AMPLITUDE``).
    Landmarks are unchanged.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    n = len(v)
    order = rng.permutation(n)
    jitter = rng.uniform(0.5, 1.5, n)
    frac = SHOT_FRACTION[level - 1] if fraction is None else float(fraction)
    amp = (SHOT_AMPLITUDE[level - 1] if amplitude is None else float(amplitude)) * _mean_edge(v, f)
    k = int(np.clip(round(frac * n), 1, n))
    idx = order[:k]
    vn = v.copy()
    vn[idx] += (amp * jitter[:k])[:, None] * _normals(v, f)[idx]
    p2p = np.arange(n)
    return _finish("shot_noise", level, mesh, frame, v, f, vn, f, p2p, lms, None,
                   {"spikes": idx, "amplitude_unit": amp})


def _ball(graph, centre, radius) -> np.ndarray:
    """``(n,) bool``: vertices closer than ``radius`` to ``centre`` along mesh edges."""
    return csgraph.dijkstra(graph, indices=int(centre), limit=radius) < radius


def _cuts_a_disc(v, f, gone) -> bool:
    """Whether removing the faces around vertices ``gone`` opens exactly one new simple
    rim and splits no component (the removed region is a topological disc)."""
    n_loops = len(boundary_loops(Mesh(v, f))) if len(boundary_edges(Mesh(v, f))) else 0
    rest = f[~gone[f].any(axis=1)]
    if len(rest) == 0:
        return False
    cut = Mesh(v, rest)
    be = boundary_edges(cut)
    if np.bincount(be.ravel(), minlength=len(v)).max() > 2:  # bow-tie vertex
        return False
    try:
        loops = boundary_loops(cut)
    except DfmError:
        return False
    used = np.zeros(len(v), dtype=bool)
    used[rest.ravel()] = True
    comp_before = connected_components(Mesh(v, f))
    rows = np.concatenate([rest[:, 0], rest[:, 1], rest[:, 2]])
    cols = np.concatenate([rest[:, 1], rest[:, 2], rest[:, 0]])
    g = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(v), len(v)))
    n_comp = csgraph.connected_components(g, directed=False)[0] - int((~used).sum())
    return len(loops) == n_loops + 1 and n_comp == comp_before


def _spread_centres(v, f, graph, rng, count, min_dist, radius):
    """Up to ``count`` random vertices, pairwise farther apart than ``min_dist``, whose
    ``radius`` ball is a disc (level-independent: ``radius`` is the largest level's)."""
    chosen = []
    for i in rng.permutation(len(v)):
        apart = all(np.linalg.norm(v[i] - v[j]) > min_dist for j in chosen)
        if apart and _cuts_a_disc(v, f, _ball(graph, i, radius)):
            chosen.append(int(i))
            if len(chosen) == count:
                break
    return np.asarray(chosen, dtype=np.int64)


def cut_holes(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
              n_holes: int = 3, radius: Optional[float] = None) -> Perturbed:
    """Remove every vertex within geodesic (edge-graph) distance ``radius`` of a few centres.

    ``n_holes`` centres are drawn pairwise more than ``2 * (HOLE_RADIUS[-1] + 2
    edges)`` apart (fewer if no more fit: ``params["centres"]``), each where a
    ball of the largest level's radius is a topological disc (so a hole never
    cuts a limb off or wraps around a thin part), the same centres at every
    level; ``radius = HOLE_RADIUS[level - 1]`` on the
    unit-area scale. The faces around removed vertices go; landmarks on
    removed vertices are dropped.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    r = HOLE_RADIUS[level - 1] if radius is None else float(radius)
    r_max = max(HOLE_RADIUS[-1], r)
    graph = _edge_graph(v, f)
    # Rims lie within r + one edge of their centre: keep the holes' rims apart.
    min_dist = 2.0 * (r_max + 2.0 * _mean_edge(v, f))
    centres = _spread_centres(v, f, graph, rng, int(n_holes), min_dist, r_max)
    if len(centres) == 0:
        raise DfmError(f"holes on {mesh.name}: no vertex whose {r_max:.3g}-ball is a disc")
    d = csgraph.dijkstra(graph, indices=centres, limit=r, min_only=True)
    gone = d < r
    vn, fn, old = _remove_faces(v, f, gone[f].any(axis=1), connected_components(mesh))
    return _finish("holes", level, mesh, frame, v, f, vn, fn, old, lms, None,
                   {"centres": centres, "radius_unit": r})


def cut_micro_holes(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
                    fraction: Optional[float] = None) -> Perturbed:
    """Many one-vertex holes: ``round(fraction * n)`` vertices removed with their faces.

    Removed vertices are at least 3 edges apart (no two holes share a rim
    vertex), drawn greedily in a seeded random order (the first ones at every
    level). ``fraction = MICRO_FRACTION[level - 1]``; fewer holes are cut if the
    mesh has no room for more (``params["count"]`` says how many).
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    n = len(v)
    a = _adjacency(n, f)
    ring2 = ((a + a @ a) > 0).tocsr()
    frac = MICRO_FRACTION[level - 1] if fraction is None else float(fraction)
    want = int(np.clip(round(frac * n), 1, n))
    locked = np.zeros(n, dtype=bool)
    chosen = []
    for i in rng.permutation(n):
        if locked[i]:
            continue
        chosen.append(int(i))
        locked[i] = True
        locked[ring2.indices[ring2.indptr[i] : ring2.indptr[i + 1]]] = True
        if len(chosen) == want:
            break
    gone = np.zeros(n, dtype=bool)
    gone[chosen] = True
    vn, fn, old = _remove_faces(v, f, gone[f].any(axis=1), connected_components(mesh))
    return _finish("micro_holes", level, mesh, frame, v, f, vn, fn, old, lms, None,
                   {"removed": np.asarray(chosen), "count": len(chosen)})


def scale_locally(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
                  radius: float = 0.15, factor: Optional[float] = None) -> Perturbed:
    """Smoothly scale a geodesic ball around a random vertex (a limb made thicker).

    Vertices within geodesic distance ``radius`` (unit-area scale) of the centre
    move to ``c + (x - c) * (1 + (factor - 1) * w)``, with ``w = (1 - (d/r)^2)^2``
    and ``c`` the ``w``-weighted centroid of the region; ``factor =
    LOCAL_SCALE[level - 1]``. Connectivity and landmarks are unchanged.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    centre = int(rng.integers(len(v)))
    d = csgraph.dijkstra(_edge_graph(v, f), indices=centre, limit=radius)
    w = np.where(d < radius, (1.0 - (np.minimum(d, radius) / radius) ** 2) ** 2, 0.0)
    c = (w[:, None] * v).sum(0) / w.sum()
    s = LOCAL_SCALE[level - 1] if factor is None else float(factor)
    vn = c + (v - c) * (1.0 + (s - 1.0) * w)[:, None]
    return _finish("local_scale", level, mesh, frame, v, f, vn, f, np.arange(len(v)), lms, None,
                   {"centre": centre, "radius_unit": radius, "factor": s})


# ---- re-sampling: random edge collapses, Delaunay flips, tangential relaxation


class _Editable:
    """A small mutable triangle mesh for local edits (collapses and flips)."""

    def __init__(self, v, f):
        self.v = v.copy()
        self.f = f.tolist()
        self.alive = [True] * len(self.f)
        self.vf = [set() for _ in range(len(v))]
        for i, tri in enumerate(self.f):
            for x in tri:
                self.vf[x].add(i)

    def nbrs(self, x):
        s = set()
        for fid in self.vf[x]:
            s.update(self.f[fid])
        s.discard(x)
        return s

    def _normals_ok(self, fids, pos_of, min_cos=0.2):
        tri = np.array([self.f[i] for i in fids])
        old = self.v[tri]
        new = old.copy()
        for x, p in pos_of.items():
            new[tri == x] = p
        n_old = _cross(old[:, 1] - old[:, 0], old[:, 2] - old[:, 0])
        n_new = _cross(new[:, 1] - new[:, 0], new[:, 2] - new[:, 0])
        lo, ln = np.linalg.norm(n_old, axis=1), np.linalg.norm(n_new, axis=1)
        return bool(np.all((n_old * n_new).sum(1) > min_cos * lo * ln) and np.all(ln > 1e-3 * lo))

    def collapse(self, u, w, max_valence=12):
        fu, fw = self.vf[u], self.vf[w]
        shared = fu & fw
        if len(shared) != 2:
            return False
        nu, nw = self.nbrs(u), self.nbrs(w)
        if len(nu) != len(fu) or len(nw) != len(fw):  # boundary vertex
            return False
        opp = set()
        for fid in shared:
            opp.update(self.f[fid])
        opp -= {u, w}
        if (nu & nw) != opp or any(len(self.vf[o]) <= 3 for o in opp):  # link condition
            return False
        if len(nu | nw) - 2 > max_valence:
            return False
        p = 0.5 * (self.v[u] + self.v[w])
        moved = [i for i in (fu | fw) if i not in shared]
        if not self._normals_ok(moved, {u: p, w: p}):
            return False
        for fid in shared:
            self.alive[fid] = False
            for x in self.f[fid]:
                self.vf[x].discard(fid)
        for fid in list(self.vf[w]):
            self.f[fid] = [u if x == w else x for x in self.f[fid]]
            self.vf[u].add(fid)
        self.vf[w] = set()
        self.v[u] = p
        return True

    def flip_pass(self):
        """One pass of Delaunay flips (opposite angles summing past pi), each face at most once."""
        fids = np.flatnonzero(self.alive)
        tri = np.asarray([self.f[i] for i in fids], dtype=np.int64)
        P = self.v
        # Half-edge j of face t goes tri[t, j] -> tri[t, j+1]; its opposite corner is tri[t, j+2].
        src = tri.ravel()
        dst = np.roll(tri, -1, axis=1).ravel()
        opp = np.roll(tri, -2, axis=1).ravel()
        face = np.repeat(fids, 3)
        n = len(P)
        key = src * n + dst
        twin_key = dst * n + src
        order = np.argsort(key)
        pos = np.searchsorted(key[order], twin_key)
        pos = np.minimum(pos, len(key) - 1)
        has = key[order][pos] == twin_key
        twin = np.where(has, order[pos], -1)
        h = np.flatnonzero(has & (src < dst))
        if len(h) == 0:
            return 0
        t = twin[h]

        def angle(o, x, y):
            e1, e2 = P[x] - P[o], P[y] - P[o]
            cos = (e1 * e2).sum(1) / np.maximum(np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300)
            return np.arccos(np.clip(cos, -1.0, 1.0))

        a, b, c, d = src[h], dst[h], opp[h], opp[t]
        total = angle(c, a, b) + angle(d, a, b)
        cand = np.flatnonzero(total > np.pi + 1e-9)
        cand = cand[np.argsort(-total[cand], kind="stable")]
        touched = set()
        flips = 0
        for k in cand.tolist():
            f1, f2 = int(face[h[k]]), int(face[t[k]])
            aa, bb, cc, dd = int(a[k]), int(b[k]), int(c[k]), int(d[k])
            if f1 in touched or f2 in touched or cc == dd:
                continue
            if dd in self.nbrs(cc) or len(self.vf[aa]) <= 3 or len(self.vf[bb]) <= 3:
                continue
            # f1 holds a->b, f2 holds b->a; the flipped faces (a, d, c) and (b, c, d) keep the orientation.
            n_old = _cross(P[bb] - P[aa], P[cc] - P[aa]) + _cross(P[aa] - P[bb], P[dd] - P[bb])
            n1 = _cross(P[dd] - P[aa], P[cc] - P[aa])
            n2 = _cross(P[cc] - P[bb], P[dd] - P[bb])
            if n1 @ n_old <= 0 or n2 @ n_old <= 0:
                continue
            self.f[f1] = [aa, dd, cc]
            self.f[f2] = [bb, cc, dd]
            self.vf[aa].discard(f2)
            self.vf[bb].discard(f1)
            self.vf[cc].add(f2)
            self.vf[dd].add(f1)
            touched.update((f1, f2))
            flips += 1
        return flips

    def compact(self):
        f = np.asarray([t for t, a in zip(self.f, self.alive) if a], dtype=np.int64)
        used = np.zeros(len(self.v), dtype=bool)
        used[f.ravel()] = True
        old = np.flatnonzero(used)
        new_of_old = np.full(len(self.v), -1, dtype=np.int64)
        new_of_old[old] = np.arange(len(old))
        return self.v[old], new_of_old[f]


def resample(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
             removed: Optional[float] = None, relax_iters: int = 3) -> Perturbed:
    """A different vertex set and connectivity on (nearly) the same surface.

    ``removed = SAMPLING_REMOVED[level - 1]`` of the vertices go by random
    (short-edge-biased, link-condition-checked) edge collapses to the midpoint;
    then Delaunay edge flips, and ``relax_iters`` rounds of tangential Laplacian
    relaxation, each followed by projection onto the input surface, so the
    output vertices lie on the input surface but (in general) on none of its
    vertices. Each landmark goes to the nearest point of the
    new surface, then to the nearest vertex of that face; all landmarks are kept.
    ``p2p_to_input`` maps each new vertex to the nearest input vertex (the same
    nearest-point rule on the input surface).
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    n = len(v)
    frac = SAMPLING_REMOVED[level - 1] if removed is None else float(removed)
    target = max(4, int(round(n * (1.0 - frac))))
    ed = _Editable(v, f)
    n_alive = n
    for _ in range(200):
        if n_alive <= target:
            break
        faces = np.asarray([t for t, a in zip(ed.f, ed.alive) if a], dtype=np.int64)
        edges, _ = _undirected_edges(faces)
        length = np.linalg.norm(ed.v[edges[:, 0]] - ed.v[edges[:, 1]], axis=1)
        order = np.argsort(length * rng.uniform(0.5, 1.5, len(edges)), kind="stable")
        locked = np.zeros(n, dtype=bool)
        done = 0
        for u, w in edges[order].tolist():
            if locked[u] or locked[w]:
                continue
            if ed.collapse(u, w):
                locked[u] = locked[w] = True
                locked[list(ed.nbrs(u))] = True
                done += 1
                n_alive -= 1
                if n_alive <= target:
                    break
        if done == 0:
            break
    for _ in range(5):
        if ed.flip_pass() == 0:
            break
    vn, fn = ed.compact()
    for _ in range(relax_iters):
        a = _adjacency(len(vn), fn)
        deg = np.asarray(a.sum(axis=1)).ravel()
        lap = (a @ vn) / deg[:, None] - vn
        nrm = _normals(vn, fn)
        lap -= (lap * nrm).sum(1, keepdims=True) * nrm
        _, vn, _ = _closest(v, f, vn + 0.5 * lap)
    carried = {}
    for key, lm in lms.items():
        _, pt, fc = _closest(vn, fn, v[lm])
        carried[key] = _nearest_corner(vn, fn, pt, fc)
    _, pt, fc = _closest(v, f, vn)
    p2p = _nearest_corner(v, f, pt, fc)
    return _finish("sampling", level, mesh, frame, v, f, vn, fn, p2p, lms, carried,
                   {"removed_fraction": 1.0 - len(vn) / n, "n_vertices": len(vn)})


# ---- topological shortcut


def _pivot_distances(graph, n_pivots=32) -> np.ndarray:
    """Edge-graph distances ``(n_pivots, n)`` from farthest-point-sampled pivot vertices."""
    n = graph.shape[0]
    rows = []
    nearest = np.full(n, np.inf)
    p = 0
    for _ in range(min(n_pivots, n)):
        d = csgraph.dijkstra(graph, indices=p)
        rows.append(d)
        nearest = np.minimum(nearest, d)
        finite = np.where(np.isfinite(nearest), nearest, -1.0)
        p = int(np.argmax(finite))
        if finite[p] <= 0:
            break
    return np.asarray(rows)


def _shortcut_candidates(v, f, graph, max_gap, min_geodesic, facing_cos=0.5, n_best=8, separation=0.1,
                         spacing=0.02):
    """Up to ``n_best`` vertex pairs close in space (< ``max_gap``) but far along the
    surface (> ``min_geodesic``) whose normals face each other, closest first, in
    distinct contact regions (endpoints together more than ``separation`` away
    from an earlier pair's).

    Pairs are searched among one vertex per ``spacing``-voxel. "Far along the
    surface" is proved with the triangle-inequality lower bound
    ``max_p |d(p, a) - d(p, b)|`` over farthest-point pivots ``p`` (pairs in
    different components count as far); pairs it cannot prove far are skipped.
    """
    nrm = _normals(v, f)
    # One vertex per voxel of side ``spacing`` (the lowest index), so that dense
    # patches do not flood the pair search.
    _, keep = np.unique(np.floor(v / spacing).astype(np.int64), axis=0, return_index=True)
    keep = np.sort(keep)
    pairs = cKDTree(v[keep]).query_pairs(max_gap, output_type="ndarray")
    if len(pairs) == 0:
        return []
    pairs = keep[pairs]
    d = v[pairs[:, 1]] - v[pairs[:, 0]]
    e = np.linalg.norm(d, axis=1)
    ok = ((nrm[pairs[:, 0]] * d).sum(1) > facing_cos * e) & ((nrm[pairs[:, 1]] * -d).sum(1) > facing_cos * e)
    pairs, e = pairs[ok], e[ok]
    if len(pairs) == 0:
        return []
    piv = _pivot_distances(graph)
    with np.errstate(invalid="ignore"):
        gap = np.abs(piv[:, pairs[:, 0]] - piv[:, pairs[:, 1]])
    gap = np.where(np.isnan(gap), np.inf, gap)  # both unreachable from a pivot: no information
    far = np.where(np.isinf(piv[:, pairs[:, 0]]) & np.isinf(piv[:, pairs[:, 1]]), 0.0, gap).max(axis=0) > min_geodesic
    pairs, e = pairs[far], e[far]
    found: List[Tuple[int, int]] = []
    for a, b in pairs[np.argsort(e, kind="stable")].tolist():
        if found:
            fa, fb = v[[x for x, _ in found]], v[[y for _, y in found]]
            da, db = np.linalg.norm(fa - v[a], axis=1), np.linalg.norm(fb - v[b], axis=1)
            ea, eb = np.linalg.norm(fb - v[a], axis=1), np.linalg.norm(fa - v[b], axis=1)
            if np.any(np.minimum(da + db, ea + eb) < separation):  # same contact region
                continue
        found.append((a, b))
        if len(found) == n_best:
            break
    return found


def _loop_area(points, axis):
    """Signed area of a closed polygon ``(l, 3)`` about unit ``axis``."""
    c = points - points.mean(0)
    return 0.5 * float(np.cross(c, np.roll(c, -1, axis=0)).sum(0) @ axis)


def _zipper(loop_a, loop_b, v, axis):
    """Triangles bridging boundary loop A with loop B (both in face orientation).

    A is walked forwards and B backwards (so both turn the same way about
    ``axis``, the direction from A's centre to B's), starting from the B vertex
    at the angle nearest to A's first vertex and merging the two loops by
    arc-length fraction, so the strip never twists. Each triangle uses a rim
    edge in the direction opposite to its face's, so orientation stays consistent.
    """
    bb = loop_b[::-1]
    u = np.cross(axis, [1.0, 0.0, 0.0])
    if np.linalg.norm(u) < 0.5:
        u = np.cross(axis, [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)

    def angle(points, centre):
        d = points - centre
        return np.arctan2(d @ w, d @ u)

    a0 = angle(v[loop_a[:1]], v[loop_a].mean(0))[0]
    diff = np.angle(np.exp(1j * (angle(v[bb], v[bb].mean(0)) - a0)))
    bb = np.roll(bb, -int(np.argmin(np.abs(diff))))

    def fractions(loop):
        seg = np.linalg.norm(v[np.roll(loop, -1)] - v[loop], axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)]) / seg.sum()  # (l + 1,), ends at 1

    ta, tb = fractions(loop_a), fractions(bb)
    p, q = len(loop_a), len(bb)
    i = j = 0
    tris = []
    while i < p or j < q:
        if j >= q or (i < p and ta[i + 1] <= tb[j + 1]):
            tris.append((loop_a[(i + 1) % p], loop_a[i], bb[j % q]))
            i += 1
        else:
            tris.append((bb[j], bb[(j + 1) % q], loop_a[i % p]))
            j += 1
    return np.asarray(tris, dtype=np.int64)


def add_shortcut(mesh: Mesh, landmarks: Mapping[str, np.ndarray], level: int, seed: SeedLike,
                 radius: Optional[float] = None, max_gap: float = 0.15, min_geodesic: float = 0.35) -> Perturbed:
    """Glue two nearby surface regions with a tube (a topological shortcut, genus + 1).

    Finds two vertices closer than ``max_gap`` in space but farther than
    ``min_geodesic`` along the surface, whose normals face each other (e.g. a
    hand near a thigh), removes a geodesic disc of radius
    ``SHORTCUT_RADIUS[level - 1]`` around each (unit-area scale) and bridges the
    two rims with one strip of triangles (orientation kept, so the mesh stays an
    oriented manifold). The Euler characteristic drops by 2; no vertex is added,
    landmarks in the discs are dropped. Candidate pairs come from distinct
    contact regions; the pair is drawn (seeded) among the three closest regions
    and is the same at every level (it must glue at every level's radius), so
    levels differ only by the size of the glued discs. ``params["pair"]``,
    ``params["gap_unit"]`` record where and how wide the bridge is.

    The tube is straight and is not checked against intersecting other parts
    of the surface (the facing-normals rule makes that unlikely).

    Raises:
      DfmError: no such pair of regions (e.g. a convex shape), or the cut discs
        do not leave exactly two simple facing rims.
    """
    lms, frame, v, f, rng = _prepare(mesh, landmarks, level, seed)
    r = SHORTCUT_RADIUS[level - 1] if radius is None else float(radius)
    r_max = max(SHORTCUT_RADIUS[-1], r)
    radii = sorted(set(SHORTCUT_RADIUS) | {r})
    graph = _edge_graph(v, f)
    n_comp = connected_components(mesh)
    candidates = _shortcut_candidates(v, f, graph, max_gap, min_geodesic)
    if not candidates:
        raise DfmError(
            f"topology on {mesh.name}: no two surface regions closer than {max_gap} (unit-area scale) "
            f"that are more than {min_geodesic} apart along the surface"
        )
    reasons = []
    # The same pair at every level: the first one that works at every level's radius, trying
    # the three closest regions in a seeded random order, then the others from the closest.
    head = min(3, len(candidates))
    for k in np.concatenate([rng.permutation(head), np.arange(head, len(candidates))]):
        a, b = candidates[k]
        try:
            for c in (a, b):
                if not _cuts_a_disc(v, f, _ball(graph, c, r_max)):
                    raise DfmError(f"the {r_max:.3g}-disc around vertex {c} is not a topological disc")
            for rr in radii[::-1]:
                glued = _glue(v, f, graph, a, b, rr, n_comp)
                if rr == r:
                    result = glued
            break
        except DfmError as e:
            reasons.append(f"pair {a}-{b}: {e}")
    else:
        raise DfmError(f"topology on {mesh.name}: none of {len(candidates)} candidate pairs could be glued "
                       f"(first reason: {reasons[0]})")
    vc, fn, old, n_tube = result
    return _finish("topology", level, mesh, frame, v, f, vc, fn, old, lms, None,
                   {"pair": np.asarray([a, b]), "gap_unit": float(np.linalg.norm(v[a] - v[b])),
                    "radius_unit": r, "tube_faces": n_tube, "rejected_pairs": len(reasons)})


def _glue(v, f, graph, a, b, r, n_comp):
    """Cut the ``r``-discs around ``a`` and ``b`` and bridge their rims; (v, f, old, n_tube)."""
    gone = _ball(graph, a, r) | _ball(graph, b, r)
    before = {frozenset(l.tolist()) for l in boundary_loops(Mesh(v, f))}
    vc, fc, old = _remove_faces(v, f, gone[f].any(axis=1), n_comp)
    loops = [l for l in boundary_loops(Mesh(vc, fc)) if frozenset(old[l].tolist()) not in before]
    if len(loops) != 2:
        raise DfmError(f"the two cut discs left {len(loops)} new rims, not 2")
    la, lb = loops
    if np.linalg.norm(vc[la].mean(0) - v[a]) > np.linalg.norm(vc[lb].mean(0) - v[a]):
        la, lb = lb, la
    axis = vc[lb].mean(0) - vc[la].mean(0)
    axis /= max(np.linalg.norm(axis), 1e-30)
    if _loop_area(vc[la], axis) * _loop_area(vc[lb][::-1], axis) <= 0:
        raise DfmError("the two rims do not face each other")
    tube = _zipper(la, lb, vc, axis)
    return vc, np.concatenate([fc, tube]), old, len(tube)


# --------------------------------------------------------------------------- dispatcher

_FUNCS: Dict[str, Callable[..., Perturbed]] = {
    "noise": add_noise,
    "shot_noise": add_shot_noise,
    "holes": cut_holes,
    "micro_holes": cut_micro_holes,
    "local_scale": scale_locally,
    "sampling": resample,
    "topology": add_shortcut,
}


def perturb(mesh: Mesh, landmarks: Mapping[str, np.ndarray], kind: str, level: int, seed: SeedLike,
            **params) -> Perturbed:
    """Apply perturbation ``kind`` (one of :data:`KINDS`) at ``level`` (1..5).

    Extra keyword ``params`` go to the perturbation's function (e.g.
    ``n_holes=5`` for ``"holes"``). Raises :class:`DfmError` for an unknown kind,
    a bad level/landmark/seed, or when no valid mesh can be produced.
    """
    if kind not in _FUNCS:
        raise DfmError(f"unknown perturbation {kind!r}; choose one of {', '.join(KINDS)}")
    try:
        return _FUNCS[kind](mesh, landmarks, level, seed, **params)
    except TypeError as e:
        if "unexpected keyword" in str(e):
            raise DfmError(f"perturbation {kind!r}: {e}") from None
        raise


_CACHE_VERSION = 1  # bump when a perturbation's output changes


def _seed_key(seed: SeedLike):
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    return [str(ss.entropy), list(map(int, ss.spawn_key))]


def perturb_cached(mesh: Mesh, landmarks: Mapping[str, np.ndarray], kind: str, level: int, seed: SeedLike,
                   use_cache: bool = True, **params) -> Perturbed:
    """:func:`perturb`, cached on disk under ``<cache>/perturb/`` keyed by the mesh
    content, the landmarks, kind, level, seed and parameters. Rejections
    (:class:`DfmError`) are not cached."""
    if isinstance(seed, np.random.Generator):
        _rng(seed)  # raises the same error as perturb
    keys = sorted(landmarks)
    key = content_key(
        np.asarray(mesh.vertices), np.asarray(mesh.faces), *[np.asarray(landmarks[k], dtype=np.int64) for k in keys],
        landmark_keys=keys, kind=kind, level=int(level) if isinstance(level, (int, np.integer)) else repr(level),
        seed=_seed_key(seed), params=params, version=_CACHE_VERSION, name=mesh.name,
    )
    arrays = cached_arrays(
        "perturb", key, lambda: perturb(mesh, landmarks, kind, level, seed, **params).to_arrays(), use_cache
    )
    return Perturbed.from_arrays(arrays)
