"""Re-sampling a triangle mesh on its own surface: a new vertex set and connectivity.

The one remesher of the library, used by the ``sampling`` perturbation
(:mod:`dfmjax.perturb`) and by the generated family (:mod:`dfmjax.synthetic`):

1. random edge collapses to the edge midpoint, short edges first (lengths
   scaled by a random factor in [0.5, 1.5]), each checked for the link
   condition, valence and face flips, in rounds of collapses whose
   neighbourhoods do not overlap, until the target vertex count;
2. Delaunay edge flips (opposite angles summing past pi);
3. rounds of tangential Laplacian relaxation, each followed by projection onto
   the input surface (:func:`dfmjax.surface.closest_on_surface`), so the new
   vertices lie on the input surface but, in general, on none of its vertices.

Vertices marked ``fixed`` are never collapsed or moved (the generated family's
landmarks). numpy/scipy, not differentiated; a pure function of its inputs and
the random generator it is given.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import numpy as np

from dfmjax.mesh import edge_graph, unique_edges, vertex_normals
from dfmjax.surface import closest_on_surface

__all__ = ["Remeshed", "remesh"]


class Remeshed(NamedTuple):
    """The output of :func:`remesh`.

    Attributes:
      vertices: ``(n', 3) float64`` new vertex positions (on the input surface).
      faces: ``(m', 3) int64``, consistently oriented like the input.
      origin: ``(n',) int64`` the input vertex each new vertex descends from (the
        endpoint that survived its collapses), in increasing order.
    """

    vertices: np.ndarray
    faces: np.ndarray
    origin: np.ndarray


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
        return self.v[old], new_of_old[f], old


def remesh(v: np.ndarray, f: np.ndarray, rng: np.random.Generator, removed: float,
           fixed: Optional[np.ndarray] = None, relax_iters: int = 3, flip_passes: int = 5) -> Remeshed:
    """Re-sample the closed or open manifold mesh ``(v, f)`` on its own surface.

    Args:
      v, f: ``(n, 3)`` vertices and ``(m, 3)`` faces (any scale; the checks are scale-free).
      rng: the random generator (the only source of randomness).
      removed: the fraction of the vertices to remove by collapses (fewer when no more
        collapse passes the checks).
      fixed: optional ``(n,) bool``: vertices never collapsed or moved.
      relax_iters: rounds of tangential relaxation + projection onto the input surface.
      flip_passes: at most this many passes of Delaunay flips.
    """
    v = np.asarray(v, dtype=np.float64)
    f = np.asarray(f, dtype=np.int64)
    n = len(v)
    frozen = np.zeros(n, dtype=bool) if fixed is None else np.asarray(fixed, dtype=bool)
    target = max(4, int(round(n * (1.0 - float(removed)))))
    ed = _Editable(v, f)
    n_alive = n
    for _ in range(200):
        if n_alive <= target:
            break
        faces = np.asarray([t for t, a in zip(ed.f, ed.alive) if a], dtype=np.int64)
        edges, _ = unique_edges(faces)
        length = np.linalg.norm(ed.v[edges[:, 0]] - ed.v[edges[:, 1]], axis=1)
        order = np.argsort(length * rng.uniform(0.5, 1.5, len(edges)), kind="stable")
        locked = frozen.copy()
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
    for _ in range(flip_passes):
        if ed.flip_pass() == 0:
            break
    vn, fn, origin = ed.compact()
    keep = frozen[origin]
    for _ in range(relax_iters):
        a = edge_graph(vn, fn, weighted=False)
        deg = np.asarray(a.sum(axis=1)).ravel()
        lap = (a @ vn) / deg[:, None] - vn
        nrm = vertex_normals(vn, fn, outward=True)
        lap -= (lap * nrm).sum(1, keepdims=True) * nrm
        _, moved, _ = closest_on_surface(v, f, vn + 0.5 * lap)
        if keep.any():
            moved[keep] = vn[keep]
        vn = moved
    return Remeshed(vn, fn, origin)
