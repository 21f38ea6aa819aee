"""Reference numpy/scipy point maps from functional maps (KD-tree), for checks and baselines.

The JAX, jit-compiled, chunked versions are in :mod:`dfmjax.pointmaps`.
"""

import numpy as np
from scipy.spatial import cKDTree


def p2p_from_fmap_np(C_ab: np.ndarray, evecs_a: np.ndarray, evecs_b: np.ndarray) -> np.ndarray:
    """``p2p_ba`` ``(n_b,)``: nearest row of ``evecs_a C_ab^T`` for each row of ``evecs_b``."""
    k_b, k_a = C_ab.shape
    emb_a = np.asarray(evecs_a)[:, :k_a] @ C_ab.T
    return cKDTree(emb_a).query(np.asarray(evecs_b)[:, :k_b])[1]
