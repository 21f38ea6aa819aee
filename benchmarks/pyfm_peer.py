"""pyFM 1.3's own axiomatic pipeline, the external peer of ``dfmjax.baselines`` (benchmark
and test use only; pyFM is the ``pyfmaps`` package of the test extra, not a library dependency).

``pyfm_maps`` returns the same layout as :func:`dfmjax.baselines.axiomatic_maps`, so
``benchmarks/reproduce.py`` scores both the same way.
"""

from __future__ import annotations

import time
from typing import Dict, Optional, Sequence

import numpy as np

from dfmjax.baselines import AxiomaticConfig

#: kind -> (orientation term, self map): the same table as dfmjax.baselines'.
KINDS = {"direct": ("preserving", False), "symmetric": ("reversing", False), "self_symmetry": ("reversing", True)}


def _pyfm_mesh(path: str, k_process: int):
    from pyFM.mesh import TriMesh

    m = TriMesh.load(path, area_normalize=True, center=True)
    m.process(k=k_process, verbose=False)
    return m


def pyfm_maps(
    path_a: str, path_b: Optional[str] = None, kinds: Sequence[str] = ("direct", "symmetric"),
    cfg: AxiomaticConfig = AxiomaticConfig(), k_process: int = 200, refine: bool = True, meshes: Optional[Dict] = None,
) -> Dict[str, Dict]:
    """pyFM 1.3's pipeline for the maps from shape a: ``TriMesh`` (unit area),
    ``FunctionalMapping.preprocess`` (WKS, ``cfg.n_descr`` energies from ``cfg.k_descr``
    eigenpairs), ``fit`` with ``cfg``'s weights and its orientation term
    (``orient_reversing`` for the symmetric map and the self-symmetry), its
    ``zoomout_refine`` to ``cfg.k_refine``.

    Args:
      path_a, path_b: mesh files (``path_b`` may be None for ``"self_symmetry"`` only).
      kinds: as :func:`axiomatic_maps`.
      meshes: optional dict path -> processed ``TriMesh``, filled and reused (eigensolves once a shape).

    Returns:
      ``kind -> {"raw": p2p (n_a,), "zoomout": p2p or None, "time_s": seconds}``, the
      same layout as :func:`axiomatic_maps` (pyFM's ``get_p2p`` of a map from the
      target to a is ``p2p_21`` with shape 2 = a).
    """
    from pyFM.functional import FunctionalMapping

    meshes = {} if meshes is None else meshes

    def mesh(path):
        if path not in meshes:
            meshes[path] = _pyfm_mesh(path, max(k_process, cfg.k_descr, cfg.k_refine))
        return meshes[path]

    out = {}
    for kind in kinds:
        orient, self_map = KINDS[kind]
        tgt_path = path_a if self_map else path_b
        if tgt_path is None:
            raise ValueError(f"kind {kind!r} needs a second shape")
        t0 = time.perf_counter()
        model = FunctionalMapping(mesh(tgt_path), mesh(path_a))  # shape 1 = target, shape 2 = a
        model.preprocess(n_descr=cfg.n_descr, descr_type="WKS", subsample_step=cfg.descr_step,
                         k_process=max(k_process, cfg.k_descr, cfg.k_refine), k_descr=cfg.k_descr)
        model.fit(K=cfg.k, w_descr=cfg.w_descr, w_lap=cfg.w_lap, w_dcomm=cfg.w_dcomm, w_orient=cfg.w_orient,
                  orient_reversing=(orient == "reversing"), use_resolvent_laplacian=(cfg.lap_mask == "resolvent"),
                  resolvent_gamma=cfg.gamma)
        raw = np.asarray(model.get_p2p(), np.int64)
        ref = None
        if refine and cfg.k_refine > cfg.k:
            nit = -(-(cfg.k_refine - cfg.k) // cfg.zoomout_step)
            C_zo = model.zoomout_refine(nit=nit, step=cfg.zoomout_step)
            ref = np.asarray(model.get_p2p(FM=C_zo), np.int64)
        out[kind] = {"raw": raw, "zoomout": ref, "time_s": time.perf_counter() - t0}
    return out
