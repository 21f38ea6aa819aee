"""Exact geodesic distances between vertex pairs (MMP via ``tvb-gdist``), cached.

Evaluating a point map needs ``d(gt_i, pred_i)`` on the target for every
landmark ``i``. Exact single-source propagation costs ~65 ms on a 5k-vertex
FAUST_r shape, so :class:`GeodesicDistances` combines two exact sources, both
cached on disk by mesh content:

1. a *local* sparse matrix of every vertex pair closer than ``cutoff`` (in
   units of sqrt(total area); computed once per shape with a truncated
   propagation from every vertex, ~20 s on FAUST_r), which answers all queries
   of a good map;
2. *full rows* from individual source vertices, computed only for queries
   beyond the cutoff, and kept, so that later pairs with the same target reuse
   them (ground-truth landmarks repeat across pairs).

Both are MMP-exact, so every reported error is exact (``mode="exact"``).
``cutoff=0`` skips the local matrix: each query's source vertex gets a
*truncated* exact row (propagation stopped at ``row_radius``, ~10 ms instead of
~65-100 ms), and only queries beyond it fall back to the full row. That is the
cheap setting when a few hundred ground-truth vertices per shape are scored
(a landmark subset on many perturbed shapes). A
cheaper ``mode="dijkstra"`` (shortest paths along mesh edges; overestimates
by ~5% on FAUST_r) exists for quick looks and is labelled so in every output.
"""

from __future__ import annotations

import glob
import os
from typing import Dict, Optional

import numpy as np
import scipy.sparse as sp

from dfmjax.cache import atomic_save_npz, cache_dir, content_key, load_npz
from dfmjax.mesh import Mesh, edge_graph, total_area

__all__ = ["GeodesicDistances", "MODES"]

MODES = ("exact", "dijkstra")


def _gdist_inputs(mesh: Mesh):
    return np.ascontiguousarray(mesh.vertices, np.float64), np.ascontiguousarray(mesh.faces, np.int32)


def _full_row(args) -> np.ndarray:
    v, f, s = args[:3]
    import gdist

    if len(args) == 3:
        return gdist.compute_gdist(v, f, np.array([s], np.int32)).astype(np.float32)
    # truncated propagation: vertices beyond the radius come back as a huge sentinel -> inf
    r = gdist.compute_gdist(v, f, np.array([s], np.int32), max_distance=float(args[3]))
    r[r > args[3] * (1 + 1e-6)] = np.inf
    return r.astype(np.float32)


class GeodesicDistances:
    """Geodesic distances on one mesh, in the mesh's own units.

    Args:
      mesh: the (target) mesh.
      mode: ``"exact"`` (MMP) or ``"dijkstra"`` (mesh-edge shortest paths, approximate).
      cutoff: radius of the precomputed local matrix, as a fraction of sqrt(total area);
        0: no local matrix; every query is answered from a truncated row of its ``src`` vertex
        (radius ``row_radius``), or from its full row when the query lies beyond.
      row_radius: with ``cutoff=0``, the truncation radius (fraction of sqrt(total area)).
      use_cache: read/write the on-disk cache.
      workers: processes for computing full rows.
    """

    def __init__(self, mesh: Mesh, mode: str = "exact", cutoff: float = 0.2, use_cache: bool = True, workers: int = 1,
                 row_radius: float = 0.15):
        if mode not in MODES:
            raise ValueError(f"unknown geodesic mode {mode!r}: expected one of {MODES}")
        self.mesh = mesh
        self.mode = mode
        if not cutoff >= 0:
            raise ValueError(f"geodesic cutoff must be >= 0, got {cutoff!r}")
        self.sqrt_area = float(np.sqrt(total_area(mesh)))
        self.cutoff = float(cutoff) * self.sqrt_area
        self.row_radius = float(row_radius) * self.sqrt_area
        self.use_cache = use_cache
        self.workers = workers
        self._key = content_key(mesh.vertices, mesh.faces, mode=mode, cutoff=float(cutoff), v=1)
        self._dir = os.path.join(cache_dir(), "geodesic", self._key)
        self._local: Optional[sp.csr_matrix] = None
        self._rows: Dict[int, np.ndarray] = {}
        self._rows_loaded = False
        self._trows: Dict[int, np.ndarray] = {}  # truncated rows (cutoff=0), radius self.row_radius

    # ---- cached pieces ----------------------------------------------------------------
    def _local_matrix(self) -> sp.csr_matrix:
        if self._local is not None:
            return self._local
        path = os.path.join(self._dir, "local.npz")
        if self.use_cache:
            self._local = self._read_local(path)
            if self._local is not None:
                return self._local
        v, f = _gdist_inputs(self.mesh)
        if self.mode == "exact":
            import gdist

            S = gdist.local_gdist_matrix(v, f, max_distance=self.cutoff)
        else:
            S = self._dijkstra_local(v, f)
        S = sp.csr_matrix(S, dtype=np.float32)
        S = S.maximum(S.T).tocsr()  # MMP is symmetric up to round-off; make lookups order-free
        S.sort_indices()
        if self.use_cache:
            atomic_save_npz(path, data=S.data, indices=S.indices, indptr=S.indptr, shape=np.array(S.shape))
        self._local = S
        return S

    def _read_local(self, path: str) -> Optional[sp.csr_matrix]:
        """The cached local matrix, or None when absent, cut short, corrupt or of another size
        (then it is recomputed and replaced, as broken eigenbasis entries are)."""
        z = load_npz(path, expect=("data", "indices", "indptr", "shape"))
        n = self.mesh.n_vertices
        if z is None or tuple(z["shape"]) != (n, n) or len(z["indptr"]) != n + 1:
            return None
        try:
            return sp.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=(n, n))
        except ValueError:
            return None

    def _dijkstra_local(self, v, f) -> sp.csr_matrix:
        from scipy.sparse.csgraph import dijkstra

        D = dijkstra(edge_graph(v, f), limit=self.cutoff)
        D[~np.isfinite(D)] = 0
        return sp.csr_matrix(D)

    def _load_rows(self):
        if self._rows_loaded:
            return
        self._rows_loaded = True
        if not self.use_cache:
            return
        n = self.mesh.n_vertices
        # a foreign, cut-short or corrupt file is skipped: its rows are recomputed (and rewritten)
        for p in sorted(glob.glob(os.path.join(self._dir, "rows-*.npz"))):
            z = load_npz(p, expect=("sources", "rows"))
            if z is not None and z["rows"].shape == (len(z["sources"]), n):
                self._rows.update((int(s), r) for s, r in zip(z["sources"], z["rows"]))
        for p in sorted(glob.glob(os.path.join(self._dir, "trows-*.npz"))):
            z = load_npz(p, expect=("sources", "rows", "radius"))
            if (z is not None and z["rows"].shape == (len(z["sources"]), n)
                    and np.isclose(float(z["radius"]), self.row_radius)):
                self._trows.update((int(s), r) for s, r in zip(z["sources"], z["rows"]))

    def _ensure_rows(self, sources: np.ndarray, truncated: bool = False) -> None:
        self._load_rows()
        store = self._trows if truncated else self._rows
        have = set(store) | (set(self._rows) if truncated else set())  # a full row answers truncated queries too
        missing = np.array(sorted({int(s) for s in sources} - have), dtype=np.int64)
        if len(missing) == 0:
            return
        v, f = _gdist_inputs(self.mesh)
        if self.mode == "exact":
            from dfmjax.parallel import map_with_progress

            extra = (self.row_radius,) if truncated else ()
            rows = map_with_progress(  # truncated rows (~10 ms each) do not pay for a process pool
                _full_row, [(v, f, int(s)) + extra for s in missing], desc=f"geodesics {self.mesh.name}",
                progress=len(missing) > 500, workers=1 if truncated else self.workers,
            )
            rows = np.stack(rows)
        else:
            from scipy.sparse.csgraph import dijkstra

            rows = dijkstra(edge_graph(v, f), indices=missing,
                            limit=self.row_radius if truncated else np.inf).astype(np.float32)
        for s, r in zip(missing, rows):
            store[int(s)] = r
        if self.use_cache:
            name = f"{'trows' if truncated else 'rows'}-{content_key(missing)[:16]}.npz"
            extra = {"radius": np.float64(self.row_radius)} if truncated else {}
            atomic_save_npz(os.path.join(self._dir, name), sources=missing, rows=rows, **extra)

    # ---- queries ------------------------------------------------------------------------
    def pairwise(self, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
        """Distances ``d(src[i], dst[i])``, ``(L,) float64``, in mesh units."""
        src = np.asarray(src, dtype=np.int64).ravel()
        dst = np.asarray(dst, dtype=np.int64).ravel()
        if src.shape != dst.shape:
            raise ValueError("src and dst must have the same length")
        n = self.mesh.n_vertices
        if len(src) and (src.min() < 0 or dst.min() < 0 or src.max() >= n or dst.max() >= n):
            raise ValueError(f"vertex index out of range for {self.mesh.name} ({n} vertices)")
        same = src == dst
        if self.cutoff > 0:
            out = np.asarray(self._local_matrix()[src, dst], dtype=np.float64).ravel()
        else:
            out = np.zeros(len(src), np.float64)
            q = np.flatnonzero(~same)
            self._ensure_rows(src[q], truncated=True)
            out[q] = [(self._rows.get(int(s_)) if int(s_) in self._rows else self._trows[int(s_)])[d]
                      for s_, d in zip(src[q], dst[q])]
            out[~np.isfinite(out)] = 0.0  # beyond the truncation radius: the full row below
        out[same] = 0.0
        todo = np.flatnonzero((out == 0) & ~same)
        if len(todo):
            self._ensure_rows(src[todo])
            out[todo] = [self._rows[int(s)][d] for s, d in zip(src[todo], dst[todo])]
        return out

    def rows(self, sources: np.ndarray) -> np.ndarray:
        """Full distance rows ``(len(sources), n) float32`` from each source vertex."""
        sources = np.asarray(sources, dtype=np.int64).ravel()
        self._ensure_rows(sources)
        return np.stack([self._rows[int(s)] for s in sources])
