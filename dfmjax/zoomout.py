"""ZoomOut map refinement (Melzi et al., SIGGRAPH Asia 2019) as a ``lax.scan``.

Starting from ``C_ab`` of size ``(k_b0, k_a0)``, each iteration turns the
current map into a point map ``p2p_ba`` (nearest neighbours in the spectral
embedding, :func:`dfmjax.pointmaps.p2p_from_fmap`) and back into a functional
map with ``step`` more eigenfunctions on each side
(:func:`dfmjax.pointmaps.fmap_from_p2p`), until both sides reach ``k_end``.
The returned point map is the one of the final ``(k_end, k_end)`` map. This is
the same schedule as pyFM's ``zoomout_refine(FM_12, evects1, evects2, nit, step)``
with ``nit = (k_end - k_start) / step`` (shape 1 = a, shape 2 = b).

Static shapes: inside a scan every array has a fixed width ``w`` and the
inactive eigenvectors (columns ``>= k`` at the current iteration) are masked to
zero, which leaves the embedding distances and the fitted maps exactly as with
truncated bases. To avoid paying for 100 columns while ``k`` is still 30, the
iterations are split into a few consecutive scans of increasing width (widths
rounded up to ``width_quantum``); all of them live in ONE jit-compiled
function, compiled once per (n_a, n_b, k_start, k_end, step).
``width_quantum=None`` gives a single scan at width ``k_end`` (same result).

Padding: ``mask_a``/``mask_b`` (1 real, 0 padding) let callers bucket vertex
counts: padded vertices of a are never matched, padded vertices of b do not
enter the fitted maps (their entries of the returned ``p2p_ba`` are arbitrary).
"""

from __future__ import annotations

import functools
from typing import List, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from dfmjax.pointmaps import DEFAULT_CHUNK, fmap_from_p2p, nn_core, nn_search

__all__ = [
    "zoomout_schedule",
    "zoomout",
    "zoomout_from_p2p",
    "refine_map",
    "zoomout_flops",
    "zoomout_bijective",
]


def zoomout_schedule(k_a0: int, k_b0: int, k_end: int, step: int) -> Tuple[List[int], List[int]]:
    """Active sizes ``(ka[t], kb[t])`` for ``t = 0..nit``: ``min(k0 + t * step, k_end)``."""
    if step < 1:
        raise ValueError("step must be >= 1")
    if max(k_a0, k_b0) > k_end:
        raise ValueError(f"initial map ({k_b0}, {k_a0}) is larger than k_end={k_end}")
    nit = -(-(k_end - min(k_a0, k_b0)) // step)
    ka = [min(k_a0 + t * step, k_end) for t in range(nit + 1)]
    kb = [min(k_b0 + t * step, k_end) for t in range(nit + 1)]
    return ka, kb


def _segments(ka, kb, k_end, quantum):
    """Consecutive iterations grouped by static width: list of (width, [t...])."""
    segs = []
    for t in range(len(ka) - 1):
        need = max(ka[t], kb[t], ka[t + 1], kb[t + 1])
        w = k_end if not quantum else min(k_end, -(-need // quantum) * quantum)
        if segs and segs[-1][0] == w:
            segs[-1][1].append(t)
        else:
            segs.append((w, [t]))
    return segs


def zoomout_flops(n_a: int, n_b: int, k_a0: int, k_b0: int, k_end: int, step: int) -> float:
    """Nominal floating-point operations of ZoomOut at the active sizes (no masking waste).

    Per iteration: embedding ``2 n_a k_a k_b``, distances ``2 n_a n_b k_b``,
    refit ``2 n_b k_b' k_a'``; plus the final point map. Used for roofline figures.
    """
    ka, kb = zoomout_schedule(k_a0, k_b0, k_end, step)
    f = 0.0
    for t in range(len(ka)):
        f += 2.0 * n_a * ka[t] * kb[t] + 2.0 * n_a * n_b * kb[t]
        if t + 1 < len(ka):
            f += 2.0 * n_b * ka[t + 1] * kb[t + 1]
    return f


def _widen(C, w: int, w_prev: int):
    """A scan's carried ``(w_prev, w_prev)`` map at the next segment's width ``w`` (cut or zero-padded)."""
    return C[:w, :w] if w <= w_prev else jnp.pad(C, ((0, w - w_prev), (0, w - w_prev)))


@functools.partial(jax.jit, static_argnames=("k_end", "step", "chunk", "width_quantum", "involutive", "nn"))
def _zoomout_jit(C0, evecs_a, evecs_b, mass_b, mask_a, mask_b, guide_a=None, guide_b=None, *, k_end, step, chunk,
                 width_quantum, involutive=False, nn="auto"):
    k_b0, k_a0 = C0.shape
    ka, kb = zoomout_schedule(k_a0, k_b0, k_end, step)
    segs = _segments(ka, kb, k_end, width_quantum)
    f32 = jnp.float32

    phi_a = jnp.asarray(evecs_a[:, :k_end], f32)
    phi_b = jnp.asarray(evecs_b[:, :k_end], f32)
    if mask_a is not None:
        phi_a = jnp.where(jnp.asarray(mask_a)[:, None] > 0, phi_a, 0.0)
    if mask_b is not None:
        phi_b = jnp.where(jnp.asarray(mask_b)[:, None] > 0, phi_b, 0.0)

    if mass_b is not None:
        wb = jnp.asarray(mass_b, f32)
        if mask_b is not None:
            wb = jnp.where(jnp.asarray(mask_b) > 0, wb, 0.0)
        proj_b = phi_b * wb[:, None]  # C = proj_b^T Phi_a[p2p]
        q_b = r_b = None
    else:
        # Nested least squares: Phi_b[:, :k] = Q[:, :k] R[:k, :k] for every k.
        q_b, r_b = jnp.linalg.qr(phi_b)  # (n_b, k_end), (k_end, k_end)
        proj_b = None

    def fit(pulled, w, kb_next):
        """C (w, w) from the pulled-back eigenvectors (n_b, w), rows >= kb_next zero."""
        rows = lax.broadcasted_iota(jnp.int32, (w, 1), 0) < kb_next  # (w, 1)
        if proj_b is not None:
            return jnp.where(rows, proj_b[:, :w].T @ pulled, 0.0)
        g = jnp.where(rows, q_b[:, :w].T @ pulled, 0.0)
        active = rows & rows.T
        r = jnp.where(active, r_b[:w, :w], jnp.eye(w, dtype=f32))
        return jax.scipy.linalg.solve_triangular(r, g, lower=False)

    search = nn_search(nn, phi_a[:, :20], phi_b[:, :20], mask_a, mask_b, chunk)  # tiles cut once

    def point_map(C, pa, pb, kb_t, w):
        cols = lax.broadcasted_iota(jnp.int32, (1, w), 1) < kb_t
        emb_a = pa @ C.T  # (n_a, w): C is zero outside its active block
        emb_b = jnp.where(cols, pb, 0.0)
        if guide_a is not None:  # feature-guided: the guides' distance is added to the spectral one
            emb_a = jnp.concatenate([emb_a, guide_a.astype(f32)], axis=1)
            emb_b = jnp.concatenate([emb_b, guide_b.astype(f32)], axis=1)
        return search(emb_a, emb_b)

    C = jnp.zeros((k_end, k_end), f32).at[:k_b0, :k_a0].set(jnp.asarray(C0, f32))
    w_prev = k_end
    for w, ts in segs:
        pa, pb = phi_a[:, :w], phi_b[:, :w]
        Cw = _widen(C, w, w_prev)
        xs = (
            jnp.asarray([kb[t] for t in ts], jnp.int32),
            jnp.asarray([ka[t + 1] for t in ts], jnp.int32),
            jnp.asarray([kb[t + 1] for t in ts], jnp.int32),
        )

        def body(Cc, x, pa=pa, pb=pb, w=w):
            kb_t, ka_n, kb_n = x
            p2p = point_map(Cc, pa, pb, kb_t, w)
            cols = lax.broadcasted_iota(jnp.int32, (1, w), 1) < ka_n
            pulled = jnp.where(cols, pa[p2p], 0.0)  # (n_b, w)
            Cn = fit(pulled, w, kb_n)
            if involutive:  # a self map a -> a: an orthogonal involution is symmetric
                Cn = 0.5 * (Cn + Cn.T)
            return Cn, None

        C, _ = lax.scan(body, Cw, xs)
        w_prev = w
    p2p = point_map(C, phi_a, phi_b, k_end, k_end)
    return C, p2p


def zoomout(
    C_ab,
    evecs_a,
    evecs_b,
    k_end: int = 100,
    step: int = 1,
    mass_b=None,
    mask_a=None,
    mask_b=None,
    chunk: int = DEFAULT_CHUNK,
    width_quantum: Optional[int] = 16,
    involutive: bool = False,
    samples_a=None,
    samples_b=None,
    guide_a=None,
    guide_b=None,
    nn: str = "auto",
):
    """Refine a functional map a -> b with ZoomOut.

    Args:
      C_ab: ``(k_b0, k_a0)`` initial map, functions on a -> functions on b
        (k_start = its shape, typically 30).
      evecs_a: ``(n_a, K_a)`` eigenvectors of a, ``K_a >= k_end``.
      evecs_b: ``(n_b, K_b)`` eigenvectors of b, ``K_b >= k_end``.
      k_end: final size (both sides).
      step: eigenfunctions added per iteration (both sides).
      mass_b: optional ``(n_b,)`` vertex areas of b: the map is refitted as
        ``Phi_b^T M_b Phi_a[p2p]`` (pyFM's ``mesh_zoomout_refine``); without it by
        least squares (pyFM's ``zoomout_refine`` without ``A2``).
      mask_a, mask_b: optional ``(n,)`` padding masks (1 real, 0 padding).
      chunk: nearest-neighbour queries per chunk (bounds memory to ``chunk * n_a``).
      width_quantum: static width granularity of the scans (None: one scan at k_end).
      involutive: for a self map (a = b, square ``C_ab``): every refitted map is replaced
        by its symmetric part ``(C + C^T) / 2``, the nearest map that is an orthogonal
        involution's (``C^2 = I`` with ``C = C^T``), so the refined self-symmetry stays
        one (:func:`dfmjax.refine.refine_six`).
      samples_a, samples_b: optional ``(s_a,)`` / ``(s_b,)`` vertex indices (e.g.
        :func:`dfmjax.surface.farthest_point_sample`): the iterations run on these
        vertices only, the maps refitted by least squares on them (the sub-sampled
        ZoomOut of Melzi et al., ``(n / s)^2`` times fewer nearest-neighbour flops), and
        only the final point map uses every vertex. ``mass_b`` is then unused.
      guide_a, guide_b: optional ``(n_a, d)`` / ``(n_b, d)`` per-vertex features, already
        weighted (:func:`dfmjax.refine.feature_guides`): every point-map step, the final one
        included, sends vertex y of b to the vertex x of a minimising
        ``|(Phi_a C_ab^T)[x] - Phi_b[y]|^2 + |guide_a[x] - guide_b[y]|^2`` (feature-guided
        ZoomOut); the refits are unchanged. Without them: plain ZoomOut.
      nn: the nearest-neighbour search of the point-map steps: ``"brute"``
        (:func:`dfmjax.pointmaps.nn_core`), ``"pruned"`` (branch and bound over spatial tiles,
        :mod:`dfmjax.pruned_nn`: the same neighbours up to float32 rounding of near-ties,
        several times faster at 100k vertices) or ``"auto"`` (pruned when both point sets the
        iterations run on have :data:`dfmjax.pruned_nn.PRUNED_MIN_VERTICES` or more).

    Returns:
      ``(C_ab (k_end, k_end) float32, p2p_ba (n_b,) int32)``: the refined map
      and the point map b -> a it induces (indices into a).
    """
    C_ab = jnp.asarray(C_ab, jnp.float32)
    if C_ab.ndim != 2:
        raise ValueError(f"C_ab must be 2-D, got {C_ab.shape}")
    for name, ev in (("evecs_a", evecs_a), ("evecs_b", evecs_b)):
        if ev.shape[1] < k_end:
            raise ValueError(f"{name} has {ev.shape[1]} columns, k_end={k_end} needed")
    wq = None if not width_quantum else int(width_quantum)
    if involutive and (C_ab.shape[0] != C_ab.shape[1] or evecs_a.shape != evecs_b.shape):
        raise ValueError("involutive=True is for a self map: square C_ab and one shape's eigenvectors")
    if (samples_a is None) != (samples_b is None):
        raise ValueError("give both samples_a and samples_b, or neither")
    if (guide_a is None) != (guide_b is None):
        raise ValueError("give both guide_a and guide_b, or neither")
    if guide_a is not None:
        guide_a, guide_b = jnp.asarray(guide_a, jnp.float32), jnp.asarray(guide_b, jnp.float32)
        if (guide_a.shape[0], guide_b.shape[0]) != (evecs_a.shape[0], evecs_b.shape[0]) or \
                guide_a.shape[1] != guide_b.shape[1]:
            raise ValueError(f"guides {guide_a.shape} / {guide_b.shape} do not fit eigenvectors "
                             f"{evecs_a.shape} / {evecs_b.shape}")
    if samples_a is not None:
        sa, sb = jnp.asarray(samples_a, jnp.int32), jnp.asarray(samples_b, jnp.int32)
        ev_a, ev_b = jnp.asarray(evecs_a, jnp.float32), jnp.asarray(evecs_b, jnp.float32)
        g = (None, None) if guide_a is None else (guide_a[sa], guide_b[sb])
        C_end, _ = _zoomout_jit(C_ab, ev_a[sa], ev_b[sb], None, None, None, *g, k_end=int(k_end), step=int(step),
                                chunk=int(chunk), width_quantum=wq, involutive=bool(involutive), nn=nn)
        from dfmjax.pointmaps import p2p_from_fmap

        mask = None if mask_a is None else jnp.asarray(mask_a, jnp.float32)
        return C_end, p2p_from_fmap(C_end, ev_a[:, :k_end], ev_b[:, :k_end], mask, chunk=int(chunk),
                                    guide_a=guide_a, guide_b=guide_b, nn=nn)
    return _zoomout_jit(
        C_ab,
        jnp.asarray(evecs_a, jnp.float32),
        jnp.asarray(evecs_b, jnp.float32),
        None if mass_b is None else jnp.asarray(mass_b, jnp.float32),
        None if mask_a is None else jnp.asarray(mask_a, jnp.float32),
        None if mask_b is None else jnp.asarray(mask_b, jnp.float32),
        guide_a,
        guide_b,
        k_end=int(k_end),
        step=int(step),
        chunk=int(chunk),
        width_quantum=wq,
        involutive=bool(involutive),
        nn=nn,
    )


def zoomout_from_p2p(p2p_ba, evecs_a, evecs_b, k_start: int = 30, k_end: int = 100, step: int = 1, mass_b=None, **kw):
    """ZoomOut started from a point map b -> a (converted to a ``(k_start, k_start)`` map first).

    Same arguments as :func:`zoomout` plus ``p2p_ba (n_b,)`` and ``k_start``.
    Returns ``(C_ab (k_end, k_end), p2p_ba (n_b,))``.
    """
    C0 = fmap_from_p2p(
        jnp.asarray(p2p_ba),
        jnp.asarray(evecs_a[:, :k_start], jnp.float32),
        jnp.asarray(evecs_b[:, :k_start], jnp.float32),
        None if mass_b is None else jnp.asarray(mass_b, jnp.float32),
        kw.get("mask_b"),
    )
    return zoomout(C0, evecs_a, evecs_b, k_end=k_end, step=step, mass_b=mass_b, **kw)


def refine_map(C_ab, basis_a, basis_b, k_end: int = 100, step: int = 1, direction: str = "ba", use_mass: bool = True, **kw):
    """Convenience: ZoomOut with :class:`dfmjax.spectral.Basis` objects, point map in either direction.

    Args:
      C_ab: ``(k_b0, k_a0)`` map a -> b (e.g. ``SixMaps.direct_mn`` with a = M, b = N,
        or ``SixMaps.self_m`` with a = b = M).
      basis_a, basis_b: bases with at least ``k_end`` eigenpairs.
      direction: ``"ba"`` refines ``C_ab`` and returns ``(C_ab, p2p_ba)``;
        ``"ab"`` refines the reverse map started from ``C_ab^T`` (the inverse of
        a map between orthonormal bases when it is orthogonal, i.e. for
        near-isometries) and returns ``(C_ba, p2p_ab)`` (length n_a, indices into b).
        When a separately estimated ``C_ba`` is available (e.g. ``SixMaps.direct_nm``),
        prefer ``refine_map(C_ba, basis_b, basis_a)``.
      use_mass: refit with the target's vertex areas (pyFM's mesh_zoomout_refine).

    Returns:
      numpy ``(C (k_end, k_end) float32, p2p int32)`` as described above.
    """
    if direction not in ("ba", "ab"):
        raise ValueError("direction must be 'ba' or 'ab'")
    C = np.asarray(C_ab)
    if direction == "ab":
        C, basis_a, basis_b = C.T, basis_b, basis_a
    C_out, p2p = zoomout(
        C,
        basis_a.evecs,
        basis_b.evecs,
        k_end=k_end,
        step=step,
        mass_b=basis_b.mass if use_mass else None,
        **kw,
    )
    return np.asarray(C_out), np.asarray(p2p)


@functools.partial(jax.jit, static_argnames=("k_end", "step", "chunk", "width_quantum"))
def _bijective_jit(C_ab0, C_ba0, evecs_a, evecs_b, mass_a, mass_b, mask_a, mask_b, *, k_end, step, chunk,
                   width_quantum):
    k0 = C_ab0.shape[0]
    ks, _ = zoomout_schedule(k0, k0, k_end, step)
    segs = _segments(ks, ks, k_end, width_quantum)
    f32 = jnp.float32
    phi_a = jnp.where(mask_a[:, None] > 0, evecs_a[:, :k_end], 0.0).astype(f32)
    phi_b = jnp.where(mask_b[:, None] > 0, evecs_b[:, :k_end], 0.0).astype(f32)
    wa = jnp.where(mask_a > 0, mass_a, 0.0).astype(f32)
    wb = jnp.where(mask_b > 0, mass_b, 0.0).astype(f32)

    def maps(C_ab, C_ba, pa, pb, k, w):
        """Both point maps from one joint embedding: x on a is [Phi_a C_ab^T, Phi_a], y on b is
        [Phi_b, Phi_b C_ba^T]; p2p_ba[y] and p2p_ab[x] minimise the same distance."""
        cols = lax.broadcasted_iota(jnp.int32, (1, w), 1) < k
        emb_a = jnp.concatenate([pa @ C_ab.T, jnp.where(cols, pa, 0.0)], axis=1)
        emb_b = jnp.concatenate([jnp.where(cols, pb, 0.0), pb @ C_ba.T], axis=1)
        return nn_core(emb_a, emb_b, mask_a, chunk), nn_core(emb_b, emb_a, mask_b, chunk)

    def fit(pulled, proj, k, w):
        rows = lax.broadcasted_iota(jnp.int32, (w, 1), 0) < k
        cols = lax.broadcasted_iota(jnp.int32, (1, w), 1) < k
        return jnp.where(rows & cols, proj.T @ pulled, 0.0)

    C_ab = jnp.zeros((k_end, k_end), f32).at[:k0, :k0].set(C_ab0.astype(f32))
    C_ba = jnp.zeros((k_end, k_end), f32).at[:k0, :k0].set(C_ba0.astype(f32))
    w_prev = k_end
    for w, ts in segs:
        pa, pb = phi_a[:, :w], phi_b[:, :w]

        def body(carry, x, pa=pa, pb=pb, w=w):
            k_t, k_n = x
            Cab, Cba = carry
            p2p_ba, p2p_ab = maps(Cab, Cba, pa, pb, k_t, w)
            Cab = fit(pa[p2p_ba], pb * wb[:, None], k_n, w)  # Phi_b^T M_b Phi_a[p2p_ba]
            Cba = fit(pb[p2p_ab], pa * wa[:, None], k_n, w)
            return (Cab, Cba), None

        xs = (jnp.asarray([ks[t] for t in ts], jnp.int32), jnp.asarray([ks[t + 1] for t in ts], jnp.int32))
        (C_ab, C_ba), _ = lax.scan(body, (_widen(C_ab, w, w_prev), _widen(C_ba, w, w_prev)), xs)
        w_prev = w
    p2p_ba, p2p_ab = maps(C_ab, C_ba, phi_a, phi_b, k_end, k_end)
    return C_ab, C_ba, p2p_ba, p2p_ab


def zoomout_bijective(C_ab, C_ba, evecs_a, evecs_b, mass_a, mass_b, k_end: int = 100, step: int = 1,
                      mask_a=None, mask_b=None, chunk: int = DEFAULT_CHUNK, width_quantum: Optional[int] = 16):
    """ZoomOut of a map and its inverse together, each point map chosen with both in view.

    The point-map step minimises, for a vertex ``x`` of a and ``y`` of b,
    ``|(Phi_a C_ab^T)[x] - Phi_b[y]|^2 + |Phi_a[x] - (Phi_b C_ba^T)[y]|^2`` (the
    bijectivity term of Ren et al. 2021's discrete optimisation), ``p2p_ba`` over x and
    ``p2p_ab`` over y; each map is then refitted from its point map with one more
    eigenfunction, mass-weighted, as in :func:`zoomout`. Twice the nearest-neighbour work
    of two independent ZoomOuts. For a self map pass ``C_ab = C_ba`` and one shape twice.

    Args:
      C_ab, C_ba: ``(k0, k0)`` initial maps a -> b and b -> a.
      evecs_a, evecs_b: ``(n, K)`` eigenvectors, ``K >= k_end``; mass_a, mass_b: ``(n,)`` areas.
      mask_a, mask_b: optional padding masks (1 real, 0 padding).

    Returns:
      ``(C_ab, C_ba, p2p_ba (n_b,) into a, p2p_ab (n_a,) into b)``, maps ``(k_end, k_end)``.
    """
    C_ab, C_ba = jnp.asarray(C_ab, jnp.float32), jnp.asarray(C_ba, jnp.float32)
    if C_ab.shape != C_ba.shape or C_ab.shape[0] != C_ab.shape[1]:
        raise ValueError(f"C_ab and C_ba must be square and of one size, got {C_ab.shape} and {C_ba.shape}")
    ones = lambda e: jnp.ones(e.shape[0], jnp.float32)  # noqa: E731
    return _bijective_jit(C_ab, C_ba, jnp.asarray(evecs_a, jnp.float32), jnp.asarray(evecs_b, jnp.float32),
                          jnp.asarray(mass_a, jnp.float32), jnp.asarray(mass_b, jnp.float32),
                          ones(evecs_a) if mask_a is None else jnp.asarray(mask_a, jnp.float32),
                          ones(evecs_b) if mask_b is None else jnp.asarray(mask_b, jnp.float32),
                          k_end=int(k_end), step=int(step), chunk=int(chunk),
                          width_quantum=None if not width_quantum else int(width_quantum))
