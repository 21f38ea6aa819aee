"""Collection consensus of point maps: every map of a collection re-chosen, vertex by vertex,
among the routes that reach the same target through the collection's other shapes.

For a collection of shapes with all ordered pairs matched (direct maps ``direct[(a, b)]``,
symmetric maps ``symmetric[(a, b)]``) and every shape's self-symmetry map ``self_maps[a]``,
each map has, besides itself, compositions that should land on the same vertex:

* direct ``a -> b``: ``direct_cb o direct_ac`` for every other shape ``c``;
* symmetric ``a -> b``: ``self_b o direct_ab``, ``direct_ab o self_a``, and through every
  ``c``: ``symmetric_cb o direct_ac`` and ``direct_cb o symmetric_ac``;
* self-symmetry of ``a``: through every ``b``: ``symmetric_ba o direct_ab``,
  ``direct_ba o symmetric_ab`` and ``direct_ba o self_b o direct_ab``.

Vertex ``x`` then goes to the **medoid** of its candidates on the target (the candidate
whose summed Euclidean distance to the others is least), which keeps the map where most
routes agree and overrides it where it is an outlier. This is a transductive refinement:
it reads every other map of the collection (never ground truth), so a figure made with it
is a collection figure, not a per-pair one. Not differentiated; :func:`medoid_rows` is the
jit-able kernel that :mod:`dfmjax.refine` also uses within one pair.

Point maps follow :func:`dfmjax.metrics.landmark_errors`: ``p2p_ab`` is ``(n_a,) int``,
vertex ``i`` of ``a`` goes to vertex ``p2p_ab[i]`` of ``b``.
"""

from __future__ import annotations

from typing import Dict, List, Mapping, Sequence, Tuple

import numpy as np

Pair = Tuple[str, str]

__all__ = ["medoid_rows", "medoid_map", "consensus_candidates", "consensus_maps"]


def medoid_rows(candidates, xyz_tgt):
    """Per source vertex, the candidate nearest (summed Euclidean distance) to the others.

    The kernel of :func:`medoid_map`, in ``jax.numpy`` so that it also runs inside a jitted
    refinement (:class:`dfmjax.refine.RefineConfig` ``pair_consensus``).

    Args:
      candidates: ``(C, b) int``: ``C`` point maps of the same ``b`` source vertices into the
        target; row 0 wins ties.
      xyz_tgt: ``(m, 3)`` target vertex positions.

    Returns:
      ``(b,) int32`` point map into the target.
    """
    import jax.numpy as jnp

    P = jnp.asarray(candidates, jnp.int32)
    pos = jnp.asarray(xyz_tgt, jnp.float32)[P]  # (C, b, 3)
    cost = jnp.sqrt(((pos[:, None] - pos[None, :]) ** 2).sum(-1)).sum(axis=1)  # (C, b)
    return jnp.take_along_axis(P, jnp.argmin(cost, axis=0)[None], axis=0)[0]


def medoid_map(candidates: np.ndarray, xyz_tgt: np.ndarray, chunk: int = 2048) -> np.ndarray:
    """Per source vertex, the candidate target vertex nearest (summed Euclidean distance) to
    the other candidates (:func:`medoid_rows` over blocks of source vertices).

    Args:
      candidates: ``(C, n) int``: ``C`` point maps from the same ``n`` source vertices into
        the target; row 0 wins ties (pass the map being refined first).
      xyz_tgt: ``(m, 3)`` target vertex positions.
      chunk: source vertices per block (bounds the ``(C, C, chunk)`` distance block).

    Returns:
      ``(n,) int64`` point map into the target.
    """
    P = np.asarray(candidates, dtype=np.int64)
    if P.ndim != 2 or P.shape[0] < 1:
        raise ValueError(f"candidates must be (C, n) with C >= 1, got shape {P.shape}")
    X = np.asarray(xyz_tgt, dtype=np.float32)
    out = np.empty(P.shape[1], np.int64)
    for s in range(0, P.shape[1], chunk):
        out[s:s + chunk] = np.asarray(medoid_rows(P[:, s:s + chunk], X))
    return out


def _check(names, direct, symmetric, self_maps, xyz):
    missing = [f"{kind}[{key!r}]" for kind, maps in (("direct", direct), ("symmetric", symmetric))
               for key in ((a, b) for a in names for b in names if a != b) if key not in maps]
    missing += [f"{kind}[{a!r}]" for kind, maps in (("self_maps", self_maps), ("xyz", xyz))
                for a in names if a not in maps]
    if missing:
        raise ValueError(f"consensus needs every ordered pair and shape of the collection; missing "
                         f"{', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''}")


def consensus_candidates(
    names: Sequence[str],
    direct: Mapping[Pair, np.ndarray],
    symmetric: Mapping[Pair, np.ndarray],
    self_maps: Mapping[str, np.ndarray],
) -> Tuple[Dict[Pair, List[np.ndarray]], Dict[Pair, List[np.ndarray]], Dict[str, List[np.ndarray]]]:
    """Every map's routes through the collection (module docstring), the map itself first.

    Args: as :func:`consensus_maps` (without ``xyz``).

    Returns:
      ``(direct, symmetric, self_maps)``: the same keys, each a list of ``(n_a,) int`` point
      maps that should all equal the map of that key when every input map is right.
    """
    names = list(names)
    if len(names) < 2:
        raise ValueError(f"consensus needs a collection of at least two shapes, got {len(names)}")
    D, Y, S = direct, symmetric, self_maps
    d_c, y_c, s_c = {}, {}, {}
    for a in names:
        for b in names:
            if a == b:
                continue
            others = [c for c in names if c not in (a, b)]
            d_c[(a, b)] = [D[(a, b)]] + [D[(c, b)][D[(a, c)]] for c in others]
            y_c[(a, b)] = [Y[(a, b)], S[b][D[(a, b)]], D[(a, b)][S[a]]]
            for c in others:
                y_c[(a, b)] += [Y[(c, b)][D[(a, c)]], D[(c, b)][Y[(a, c)]]]
        s_c[a] = [S[a]]
        for b in names:
            if b != a:
                s_c[a] += [Y[(b, a)][D[(a, b)]], D[(b, a)][Y[(a, b)]], D[(b, a)][S[b][D[(a, b)]]]]
    return d_c, y_c, s_c


def consensus_maps(
    names: Sequence[str],
    direct: Mapping[Pair, np.ndarray],
    symmetric: Mapping[Pair, np.ndarray],
    self_maps: Mapping[str, np.ndarray],
    xyz: Mapping[str, np.ndarray],
) -> Tuple[Dict[Pair, np.ndarray], Dict[Pair, np.ndarray], Dict[str, np.ndarray]]:
    """One round of collection consensus (module docstring) over every map of ``names``.

    Args:
      names: the collection (at least two shapes).
      direct, symmetric: ``{(a, b): (n_a,) int}`` point maps ``a -> b`` for every ordered
        pair of distinct shapes of ``names``.
      self_maps: ``{a: (n_a,) int}`` self-symmetry maps ``a -> a``.
      xyz: ``{a: (n_a, 3)}`` vertex positions (the medoid's metric).

    Returns:
      ``(direct, symmetric, self_maps)`` of the same keys and shapes; every candidate is
      built from the INPUT maps, so the result does not depend on the order of the pairs.
    """
    names = list(names)
    if len(names) < 2:
        raise ValueError(f"consensus needs a collection of at least two shapes, got {len(names)}")
    _check(names, direct, symmetric, self_maps, xyz)
    d_c, y_c, s_c = consensus_candidates(names, direct, symmetric, self_maps)
    return ({k: medoid_map(c, xyz[k[1]]) for k, c in d_c.items()},
            {k: medoid_map(c, xyz[k[1]]) for k, c in y_c.items()},
            {k: medoid_map(c, xyz[k]) for k, c in s_c.items()})
