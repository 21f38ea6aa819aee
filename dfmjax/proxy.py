"""Large meshes through a proxy: match a well-spaced ~5k-vertex version of each shape, lift the maps.

Everything of the default path (eigenbasis, network, six functional maps, refinement, the
axiomatic candidates and the label-free confidence) costs at least ``n log n`` and its refinement
``n^2``, and it was tuned on FAUST_r's 5k-vertex shapes. Above :data:`PROXY_ABOVE` vertices,
:meth:`dfmjax.inference.Matcher.match` therefore runs it on a *proxy* of each shape and lifts the
maps to every vertex of the full meshes:

1. **Proxy** (:func:`build_proxy`, cached on disk by the mesh's content): ``n_proxy``
   farthest-point samples of the mesh's vertices (among at most ``8 n_proxy`` random candidates),
   their graph-geodesic Voronoi regions (one multi-source Dijkstra along the edges of the mesh, or
   of a subdivision of it when it has fewer than 16 vertices per sample), and the *dual*
   triangulation: a triangle wherever three regions meet at a face, wound like that face. The few
   triangles that would make an edge non-manifold are dropped, the small holes that leaves are
   closed by ear clipping, and samples that pinch the surface or fall off its largest piece are
   removed (the regions grown again). Rounds of Delaunay flips and tangential relaxation (projected
   back onto the full surface) then make the triangles regular. The result is a closed manifold
   mesh on the full mesh's surface that passes :func:`dfmjax.mesh.validate_mesh`, so every part of
   the default path runs on it unchanged; :attr:`Proxy.vertex_ids` gives each proxy vertex's
   nearest full vertex and :attr:`Proxy.region` each full vertex's proxy vertex.
2. **Match** the two proxies with the matcher as it is (:func:`dfmjax.match_run.match_large`).
3. **Lift** every proxy point map ``T`` (proxy of a -> proxy of b) to the full meshes
   (:func:`lift_map`): a full vertex ``x`` of a is placed on the proxy triangle nearest to it among
   those around its region's proxy vertex (barycentric coordinates), carried to b as the same
   barycentric combination of the images of that triangle's corners (the proxy map extended
   linearly over each proxy triangle) and snapped to the nearest vertex of b's full mesh; where the
   corners' images are far apart on b (a seam of the map) it takes its dominant corner's image
   instead (``mode="nearest"`` does so everywhere). At a proxy vertex the lifted map is the proxy
   map exactly.

The threshold, the proxy size and the lift were chosen by the direct map's error on subdivided
FAUST_r test pairs, whose ground truth survives subdivision, and by time (``docs/large_meshes.md``,
``benchmarks/bench_large_meshes.py``).

Before any work, :mod:`dfmjax.proxy_cost` estimates the run's time and memory from the vertex
counts and refuses a run that cannot fit.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Dict, NamedTuple, Optional, Tuple

import numpy as np

from dfmjax.cache import cached_arrays, content_key
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, edge_graph, unique_edges, vertex_fans, vertex_normals
from dfmjax.refine import P2P_SPEC
from dfmjax.remesh import _Editable
from dfmjax.surface import _closest_on_triangles, _vertex_face_table

__all__ = ["PROXY_ABOVE", "PROXY_VERTICES", "ProxyConfig", "Proxy", "build_proxy", "lift_map", "uses_proxy",
           "figure_mesh", "resolve", "proxy_of", "lift_result"]

#: Meshes with more vertices than this are matched through proxies (either shape of a pair).
PROXY_ABOVE = 15000
#: Vertices of each proxy.
PROXY_VERTICES = 5000
#: Candidates of the farthest-point sampling, per proxy vertex.
_CANDIDATES_PER_SAMPLE = 8
_VERSION = 3


@dataclasses.dataclass(frozen=True)
class ProxyConfig:
    """When and how :meth:`Matcher.match` goes through proxies.

    Attributes:
      above: a pair one of whose meshes has more vertices than this is matched through proxies.
      n_vertices: vertices of each proxy.
      lift: ``"linear"`` (the proxy map extended linearly over each proxy triangle, then snapped
        to the nearest full vertex) or ``"nearest"`` (each full vertex takes its nearest proxy
        vertex's image).
    """

    above: int = PROXY_ABOVE
    n_vertices: int = PROXY_VERTICES
    lift: str = "linear"

    def __post_init__(self):
        if self.lift not in ("linear", "nearest"):
            raise ValueError(f"lift must be 'linear' or 'nearest', got {self.lift!r}")
        if self.n_vertices < 100 or self.above < 0:
            raise ValueError(f"n_vertices must be >= 100 and above >= 0, got {self}")


class Proxy(NamedTuple):
    """A proxy of one full mesh.

    Attributes:
      mesh: the proxy, a triangle mesh on the full mesh's surface.
      vertex_ids: ``(m,) int64`` the full mesh's vertex at (or, from a subdivided coarse mesh,
        nearest to) each proxy vertex.
      region: ``(n,) int64`` each full vertex's proxy vertex (graph-geodesic Voronoi region).
    """

    mesh: Mesh
    vertex_ids: np.ndarray
    region: np.ndarray


# ---- the proxy -------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _fps_fn(n_samples: int):
    import jax
    import jax.numpy as jnp
    from jax import lax

    def fps(pts, valid):
        d0 = jnp.where(valid, jnp.sum((pts - pts[0]) ** 2, axis=1), -1.0)
        idx0 = jnp.zeros(n_samples, jnp.int32)

        def body(i, carry):
            idx, d = carry
            j = jnp.argmax(d).astype(jnp.int32)
            return idx.at[i].set(j), jnp.minimum(d, jnp.sum((pts - pts[j]) ** 2, axis=1))

        return lax.fori_loop(1, n_samples, body, (idx0, d0))[0]

    return jax.jit(fps)


def farthest_points(vertices: np.ndarray, n_samples: int, seed: int = 0) -> np.ndarray:
    """``(n_samples,) int64`` well-spaced vertex indices: greedy farthest-point sampling (start:
    the first candidate) among at most ``8 n_samples`` candidate vertices drawn at random (all
    vertices of a smaller mesh). One compilation per ``n_samples`` (candidates are padded)."""
    import jax.numpy as jnp

    v = np.asarray(vertices, np.float64)
    n, m = len(v), int(n_samples)
    if m >= n:
        return np.arange(n, dtype=np.int64)
    c = _CANDIDATES_PER_SAMPLE * m
    cand = np.sort(np.random.default_rng(seed).choice(n, c, replace=False)) if n > c else np.arange(n)
    pts = np.zeros((c, 3), np.float32)
    pts[: len(cand)] = (v[cand] - v[cand].mean(0)).astype(np.float32)
    valid = np.arange(c) < len(cand)
    idx = np.asarray(_fps_fn(m)(jnp.asarray(pts), jnp.asarray(valid)))
    return cand[idx].astype(np.int64)


def _regions(graph, seeds: np.ndarray, n: int) -> np.ndarray:
    """``(n,) int64``: the index into ``seeds`` of each vertex's nearest seed along the edges."""
    from scipy.sparse.csgraph import dijkstra

    _, _, src = dijkstra(graph, directed=False, indices=seeds, min_only=True, return_predecessors=True)
    of = np.full(n, -1, np.int64)
    of[seeds] = np.arange(len(seeds))
    lab = of[np.maximum(src, 0)]
    lab[src < 0] = -1  # a component without a seed
    return lab


def _dual_faces(labels: np.ndarray, faces: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Triangles of the dual of the regions: one per triple of regions meeting at a full-mesh
    face (wound like it), greedily kept while no directed edge is used twice (the triples most
    faces support first), then holes of at most :data:`_MAX_HOLE` edges closed by ear clipping
    (shortest new edge first; ``pos``: the proxy vertices' positions)."""
    L = labels[faces]
    keep = (L[:, 0] != L[:, 1]) & (L[:, 1] != L[:, 2]) & (L[:, 2] != L[:, 0]) & (L >= 0).all(1)
    T = L[keep]
    if len(T) == 0:
        return np.zeros((0, 3), np.int64)
    r = np.argmin(T, axis=1)  # rotate the smallest label first (same winding): one key per triangle
    T = np.stack([T[np.arange(len(T)), (r + i) % 3] for i in range(3)], axis=1)
    _, first, support = np.unique(np.sort(T, axis=1), axis=0, return_index=True, return_counts=True)
    tri = T[first][np.argsort(-support, kind="stable")]
    used = set()
    out = []
    for t in tri.tolist():
        he = ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))
        if he[0] in used or he[1] in used or he[2] in used:
            continue
        used.update(he)
        out.append(t)
    out += _fill_holes(used, pos)
    return np.asarray(out, np.int64).reshape(-1, 3)


_MAX_HOLE = 16


def _fill_holes(used: set, pos: np.ndarray) -> list:
    """Close boundary loops of at most :data:`_MAX_HOLE` edges (``used``: the directed edges of
    the faces, updated); loops through a vertex with two boundary paths are left open."""
    nxt, bad = {}, set()
    for (i, j) in used:
        if (j, i) not in used:  # boundary half-edge i -> j: the missing face holds j -> i
            if j in nxt:
                bad.add(j)
            nxt[j] = i
    out, seen = [], set()
    for s in sorted(nxt):
        if s in seen or s in bad:
            continue
        loop, cur, ok = [s], nxt[s], True
        seen.add(s)
        while cur != s:
            if cur in seen or cur in bad or cur not in nxt or len(loop) >= _MAX_HOLE:
                ok = False
                break
            loop.append(cur)
            seen.add(cur)
            cur = nxt[cur]
        if not ok or len(loop) < 3:
            continue
        faces, trial = [], set()
        poly = list(loop)
        while len(poly) > 3:  # ear clipping: the ear whose new edge is shortest and new to the mesh
            k = len(poly)
            cost = [np.linalg.norm(pos[poly[i - 1]] - pos[poly[(i + 1) % k]]) for i in range(k)]
            for i in np.argsort(cost):
                a, c = poly[i - 1], poly[(i + 1) % k]
                if (a, c) not in used and (c, a) not in used and (a, c) not in trial and (c, a) not in trial:
                    break
            else:
                faces = None
                break
            faces.append((poly[i - 1], poly[i], poly[(i + 1) % k]))
            trial.add((c, a))  # the diagonal, as the ear's third edge
            poly.pop(i)
        if faces is None:
            continue
        faces.append(tuple(poly))
        hes = [h for t in faces for h in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))]
        if len(set(hes)) != len(hes) or any(h in used for h in hes):
            continue
        used.update(hes)
        out.extend(list(t) for t in faces)
    return out


def _clean(tri: np.ndarray, m: int) -> np.ndarray:
    """``(m,) bool``: proxy vertices to keep: used by a face of the largest connected piece and
    with a single fan of faces (not a pinch of two sheets)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    good = np.zeros(m, bool)
    if len(tri) == 0:
        return good
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]]])
    g = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(m, m))
    _, comp = connected_components(g, directed=False)
    used = np.zeros(m, bool)
    used[tri.ravel()] = True
    sizes = np.bincount(comp[used], minlength=comp.max() + 1)
    good = used & (comp == np.argmax(sizes))
    return good & (vertex_fans(tri, m) <= 1)


#: Regions are grown on a mesh with at least this many vertices per proxy vertex (a coarser
#: input is subdivided first, :mod:`dfmjax.subdivide`), so that their dual is clean.
_FINE_PER_SAMPLE = 16


#: Rounds of Delaunay edge flips and tangential relaxation of the proxy (its vertices projected
#: back onto the full surface): regular triangles (obtuse: 2% against 18% for the raw dual of a
#: subdivided FAUST_r shape at 5,000 vertices; FAUST_r's own meshes: 5%).
_RELAX = 3


def _project(fv, ff, tree, table, x):
    """Nearest points of ``x`` on the triangles around their nearest vertex of ``(fv, ff)``."""
    _, nv = tree.query(x)
    fan = table[nv]
    rows, cols = np.nonzero(fan >= 0)
    tri = ff[fan[rows, cols]]
    cp = _closest_on_triangles(x[rows], fv[tri[:, 0]], fv[tri[:, 1]], fv[tri[:, 2]])
    d = np.full(fan.shape, np.inf)
    d[rows, cols] = np.linalg.norm(cp - x[rows], axis=1)
    best = np.zeros(fan.shape, bool)
    best[np.arange(len(x)), np.argmin(d, axis=1)] = True
    pick = best[rows, cols]
    out = np.array(x, np.float64)
    out[rows[pick]] = cp[pick]
    return out


def _relax(pv, pf, fv, ff, tree, iters: int):
    """``iters`` rounds of Delaunay flips (:mod:`dfmjax.remesh`) and a tangential Laplacian step
    projected back onto the surface ``(fv, ff)``; the winding is kept."""
    table = _vertex_face_table(len(fv), ff)
    for _ in range(iters):
        ed = _Editable(pv, pf)
        for _ in range(5):
            if ed.flip_pass() == 0:
                break
        pf = np.asarray([t for t, alive in zip(ed.f, ed.alive) if alive], np.int64)
        adj = edge_graph(pv, pf, weighted=False)
        lap = (adj @ pv) / np.asarray(adj.sum(axis=1)) - pv
        nrm = vertex_normals(pv, pf, outward=True)
        lap -= (lap * nrm).sum(1, keepdims=True) * nrm
        pv = _project(fv, ff, tree, table, pv + 0.5 * lap)
    return pv, pf


def _compute_proxy(mesh: Mesh, n_proxy: int) -> Dict[str, np.ndarray]:
    v, f = mesh.vertices, mesh.faces
    n = len(v)
    s = int(np.ceil(np.sqrt(_FINE_PER_SAMPLE * n_proxy / n)))
    if s > 1:  # regions are grown on a finer mesh of the same surface; the input's vertices come first
        from dfmjax.subdivide import subdivide

        fv, ff = subdivide(v, f, s)
    else:
        fv, ff = v, f
    graph = edge_graph(fv, ff)
    seeds = np.unique(farthest_points(fv, n_proxy))
    for _ in range(10):  # drop samples that pinch the surface or fall off it; grow the regions again
        labels = _regions(graph, seeds, len(fv))
        tri = _dual_faces(labels, ff, fv[seeds])
        good = _clean(tri, len(seeds))
        if good.all():
            break
        seeds = seeds[good]
    else:
        raise DfmError(f"mesh {mesh.name!r}: no clean proxy of {n_proxy} vertices could be made (a mesh of many "
                       "small pieces?); match it without a proxy (--proxy off)")
    from scipy.spatial import cKDTree

    tree = cKDTree(fv)
    pv, tri = _relax(fv[seeds], tri, fv, ff, tree, _RELAX)
    # the regions of the relaxed vertices (for the lift), grown from their nearest fine vertices
    labels = _regions(graph, tree.query(pv)[1], len(fv))[:n]
    if (labels < 0).any():  # a piece of the mesh without a proxy vertex: the nearest one
        miss = labels < 0
        labels[miss] = cKDTree(pv).query(v[miss])[1]
    ids = cKDTree(v).query(pv)[1] if s > 1 else tree.query(pv)[1]
    return {"vertex_ids": np.asarray(ids, np.int64), "positions": pv.astype(np.float64),
            "faces": tri.astype(np.int64), "region": labels.astype(np.int64)}


def build_proxy(mesh: Mesh, n_proxy: int = PROXY_VERTICES, use_cache: bool = True) -> Proxy:
    """The proxy of ``mesh`` with about ``n_proxy`` vertices (module docstring), cached by content."""
    key = content_key(mesh.vertices, mesh.faces, n=int(n_proxy), v=_VERSION)
    out = cached_arrays("proxy", key, lambda: _compute_proxy(mesh, int(n_proxy)), use_cache)
    pm = Mesh(out["positions"], out["faces"], mesh.name)
    p = Proxy(pm, out["vertex_ids"], out["region"])
    if len(_BUILT) > 8:
        _BUILT.clear()
    _BUILT[id(mesh.vertices)] = (mesh.vertices, p)
    return p


_BUILT: Dict[int, tuple] = {}


def figure_mesh(mesh: Mesh, max_faces: int = 60000) -> Mesh:
    """``mesh`` for a figure: itself, or above ``max_faces`` faces the faces of its proxy (the
    one this process built last, else a new one of :data:`PROXY_VERTICES`) on the full mesh's own
    vertices, so that per-vertex colours of the full mesh draw as they are (matplotlib draws a few
    thousand triangles per panel in seconds, two million in many minutes)."""
    if mesh.n_faces <= max_faces or not len(mesh.faces):
        return mesh
    got = _BUILT.get(id(mesh.vertices))
    p = got[1] if got is not None and got[0] is mesh.vertices else build_proxy(mesh)
    return mesh.replace(faces=p.vertex_ids[p.mesh.faces])


# ---- the lift ----------------------------------------------------------------------------------
def _barycentric(p, a, b, c):
    """Barycentric coordinates ``(k, 3)`` of points ``p`` lying on triangles ``(a, b, c)``."""
    v0, v1, v2 = b - a, c - a, p - a
    d00, d01, d11 = (v0 * v0).sum(1), (v0 * v1).sum(1), (v1 * v1).sum(1)
    d20, d21 = (v2 * v0).sum(1), (v2 * v1).sum(1)
    den = np.maximum(d00 * d11 - d01 * d01, 1e-300)
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    w = np.stack([1 - w1 - w2, w1, w2], 1)
    w = np.clip(w, 0, None)
    return w / np.maximum(w.sum(1, keepdims=True), 1e-300)


class _LiftPlan(NamedTuple):
    """Per full vertex of the source: its proxy triangle's corners and barycentric weights."""

    corners: np.ndarray  # (n, 3) proxy vertices
    weights: np.ndarray  # (n, 3) float32


_PLANS: Dict[Tuple[int, int], tuple] = {}


def _plan(full: Mesh, proxy: Proxy, chunk: int = 65536) -> _LiftPlan:
    """Where each full vertex lies on the proxy: the nearest triangle of its region's fan."""
    ck = (id(full.vertices), id(proxy.region))
    got = _PLANS.get(ck)
    if got is not None and got[0] is full.vertices and got[1] is proxy.region:  # the cache holds both
        return got[2]
    pv, pf = proxy.mesh.vertices, proxy.mesh.faces
    table = _vertex_face_table(len(pv), pf)  # (m, F) faces around each proxy vertex
    n = full.n_vertices
    corners = np.empty((n, 3), np.int64)
    weights = np.empty((n, 3), np.float32)
    for s in range(0, n, chunk):
        x = full.vertices[s : s + chunk]
        fan = table[proxy.region[s : s + chunk]]  # (c, F)
        rows, cols = np.nonzero(fan >= 0)
        fid = fan[rows, cols]
        tri = pf[fid]
        cp = _closest_on_triangles(x[rows], pv[tri[:, 0]], pv[tri[:, 1]], pv[tri[:, 2]])
        d = np.full(fan.shape, np.inf)
        d[rows, cols] = np.linalg.norm(cp - x[rows], axis=1)
        best = np.argmin(d, axis=1)
        bf = fan[np.arange(len(x)), best]
        t = pf[bf]
        # the closest point on the chosen triangle, recomputed (cheap) for its barycentric weights
        cpb = _closest_on_triangles(x, pv[t[:, 0]], pv[t[:, 1]], pv[t[:, 2]])
        corners[s : s + chunk] = t
        weights[s : s + chunk] = _barycentric(cpb, pv[t[:, 0]], pv[t[:, 1]], pv[t[:, 2]])
    plan = _LiftPlan(corners, weights)
    if len(_PLANS) > 8:
        _PLANS.clear()
    _PLANS[ck] = (full.vertices, proxy.region, plan)
    return plan


_TREES: Dict[int, object] = {}


def _tree(full: Mesh):
    from scipy.spatial import cKDTree

    k = id(full.vertices)
    got = _TREES.get(k)
    if got is None or got[0] is not full.vertices:
        if len(_TREES) > 4:
            _TREES.clear()
        got = _TREES[k] = (full.vertices, cKDTree(full.vertices))
    return got[1]


def lift_map(p2p: np.ndarray, full_src: Mesh, proxy_src: Proxy, full_tgt: Mesh, proxy_tgt: Proxy,
             mode: str = "linear") -> np.ndarray:
    """A proxy point map ``p2p`` (proxy of src -> proxy of tgt, ``(m_src,)``) lifted to the full
    meshes: ``(n_src,) int64`` full vertices of tgt (module docstring, step 3)."""
    p2p = np.asarray(p2p, np.int64)
    img_full = proxy_tgt.vertex_ids[p2p]  # (m_src,) full tgt vertex of each proxy vertex's image
    if mode == "nearest":
        y = img_full[proxy_src.region]
        y[proxy_src.vertex_ids] = img_full  # exact at the proxy's own vertices
        return y
    plan = _plan(full_src, proxy_src)
    pos = proxy_tgt.mesh.vertices[p2p[plan.corners]]  # (n, 3, 3) images of the three corners
    target = np.einsum("nk,nkd->nd", plan.weights.astype(np.float64), pos)
    dist, y = _tree(full_tgt).query(target, workers=-1)
    # a seam of the map (corner images far apart): the dominant corner's image instead
    spread = np.linalg.norm(pos - target[:, None, :], axis=2).max(axis=1)
    h = _spacing(proxy_tgt)
    seam = spread > 3.0 * h
    dom = img_full[plan.corners[np.arange(len(plan.corners)), np.argmax(plan.weights, axis=1)]]
    y = np.where(seam | (dist > h), dom, y)
    y[proxy_src.vertex_ids] = img_full  # exact at the proxy's own vertices
    return y.astype(np.int64)


def _spacing(proxy: Proxy) -> float:
    e, _ = unique_edges(proxy.mesh.faces)
    v = proxy.mesh.vertices
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


# ---- the matcher's path ------------------------------------------------------------------------
def uses_proxy(n_a: int, n_b: int, cfg: Optional[ProxyConfig] = None) -> bool:
    """Whether a pair of ``n_a``- and ``n_b``-vertex meshes goes through proxies under ``cfg``."""
    cfg = cfg or ProxyConfig()
    return max(int(n_a), int(n_b)) > cfg.above


def resolve(proxy, mesh_a: Mesh, mesh_b: Mesh) -> Optional[ProxyConfig]:
    """The :class:`ProxyConfig` a pair is matched under, or ``None`` (match the meshes as they are).

    ``proxy``: ``None`` (the default: proxies above :data:`PROXY_ABOVE` vertices), ``False``
    (never), ``True`` (always, default settings) or a :class:`ProxyConfig` (proxies above its
    ``above``). A point cloud (no faces) has no proxy: such a pair is matched as it is."""
    if proxy is False or not (len(mesh_a.faces) and len(mesh_b.faces)):
        return None
    if proxy is True:
        return ProxyConfig()
    cfg = ProxyConfig() if proxy is None else proxy
    if not isinstance(cfg, ProxyConfig):
        raise TypeError(f"proxy must be None, a bool or a ProxyConfig, got {proxy!r}")
    return cfg if uses_proxy(mesh_a.n_vertices, mesh_b.n_vertices, cfg) else None


def proxy_of(mesh: Mesh, cfg: ProxyConfig, use_cache: bool = True) -> Proxy:
    """The proxy of ``mesh`` under ``cfg``: the mesh itself when it has at most ``cfg.n_vertices``."""
    if mesh.n_vertices <= cfg.n_vertices:
        ids = np.arange(mesh.n_vertices, dtype=np.int64)
        return Proxy(mesh, ids, ids)
    return build_proxy(mesh, cfg.n_vertices, use_cache)


def lift_result(result, full_a: Mesh, full_b: Mesh, pa: Proxy, pb: Proxy, mode: str = "linear"):
    """A :class:`~dfmjax.inference.MatchResult` of the proxies with every point map lifted to the
    full meshes: the refined maps (the result) by :func:`lift_map` in ``mode``; the raw maps, the
    feature read-outs and the candidates that were not kept by the cheap ``"nearest"`` lift (each
    full vertex takes its proxy vertex's image; a kept candidate's entry is its refined map, so
    ``candidates[chosen[n]][n] == refined[n]`` holds as it does without proxies). ``fmaps``,
    ``confidence``, ``chosen`` and ``energies`` stay those of the proxies."""
    full = {"a": (full_a, pa), "b": (full_b, pb)}
    memo: Dict[Tuple[str, str, bytes], np.ndarray] = {}

    def lift(name, p2p, how):
        _, tgt, src = P2P_SPEC[name]  # p2p_xy (x = src) comes from C_yx
        key = (how, src + tgt, np.asarray(p2p, np.int64).tobytes())
        if key not in memo:
            memo[key] = lift_map(p2p, *full[src], *full[tgt], mode=how)
        return memo[key]

    refined = {name: lift(name, v, mode) for name, v in result.refined.items()}

    def cheap(d, cand=None):
        return {name: refined[name] if cand is not None and result.chosen.get(name) == cand and
                np.array_equal(v, result.refined.get(name)) else lift(name, v, "nearest") for name, v in d.items()}

    return dataclasses.replace(result, raw=cheap(result.raw), refined=refined, readout=cheap(result.readout),
                               candidates={c: cheap(m, c) for c, m in result.candidates.items()})
