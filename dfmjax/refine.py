"""Refining the six maps of a pair: ZoomOut per map, or with the maps' symmetry structure.

The dual Siamese network gives, for shapes a (= M) and b (= N), six functional maps
(:class:`dfmjax.fmaps.SixMaps`). :func:`refine_six` turns them into refined point maps
(names of :data:`dfmjax.inference.POINT_MAPS`; ``p2p_xy`` has one entry per vertex of x,
an index into y) under a :class:`RefineConfig`:

* ``RefineConfig()`` is the paper's protocol: each map refined on its own by ZoomOut
  30 -> 100, step 1, mass-weighted refits (what every reported table uses);
* ``involutive_self``: the self maps stay orthogonal involutions during ZoomOut
  (:func:`dfmjax.zoomout.zoomout` with ``involutive=True``);
* ``symmetric``: the symmetric maps derived from the refined direct and self maps
  instead of refined on their own: ``"direct_then_self"`` sends vertex x of a to
  ``self_b[direct_ab[x]]`` (its image's mirror), ``"self_then_direct"`` to
  ``direct_ab[self_a[x]]`` (its mirror's image); both equal the symmetric map when the
  three maps are consistent (``symmetric_ab = direct_ab o self_a = self_b o direct_ab``);
* ``n_samples``: ZoomOut's iterations on that many farthest-point samples of each shape
  (the last point map on every vertex), for speed;
* ``bijective``: each map refined together with its inverse
  (:func:`dfmjax.zoomout.zoomout_bijective`: direct_ab with direct_ba, symmetric_ab with
  symmetric_ba, a self map with itself), every point map chosen with both in view.
* ``k_start``: ZoomOut starts from the top-left ``k_start x k_start`` block of each network
  map instead of the whole map (a network with a larger layer, e.g. 50 x 50, refined from
  the size the refinement was tuned at);
* ``pair_consensus``: after ZoomOut, the maps of the named kinds re-chosen vertex by vertex
  as the medoid of the routes the pair's own maps give (symmetric ``a -> b``: itself,
  ``self_b o direct_ab`` and ``direct_ab o self_a``; direct: itself, ``self_b o symmetric_ab``
  and ``symmetric_ab o self_a``; self ``a``: itself, ``direct_ba o symmetric_ab`` and
  ``symmetric_ba o direct_ab``, the two ways round through the partner;
  :func:`dfmjax.consensus.medoid_map` on the target's vertex positions, which ``shapes`` must
  then carry as ``xyz``). It reads nothing outside the pair,
  unlike the collection consensus of :mod:`dfmjax.consensus`. On the validation split it
  helps the symmetric maps, whose routes through the better direct maps outvote their own
  errors, and harms the direct maps, outvoted by two routes through the worse symmetric ones
  (``refine_point10k_pair.md``);
* ``feature_weight``: feature-guided ZoomOut (:func:`dfmjax.zoomout.zoomout` with
  guides): every point-map step also compares the network's per-vertex features
  ``[Feat1, Feat2]`` of the two shapes, in the pairing the map's functional map was solved
  with (direct: ``[F1, F2]`` against ``[G1, G2]``; symmetric and self: the target's halves
  swapped, ``[F2, F1]``), each channel scaled to unit area-weighted mean square and the
  whole to the spectral embedding's size, times the weight (:func:`feature_guides`);
  ``self_feature_weight`` gives the self maps their own weight (on the validation split the
  self maps gain from a larger one than the direct maps: ``refine_point10k_selfw.md``).

Which of these helps is measured on the validation split by
``experiments/refine_ablation.py`` (``benchmarks/results/refine_ablation.{json,md}``).
"""

from __future__ import annotations

import dataclasses
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import jax.numpy as jnp
from jax import lax

from dfmjax.consensus import medoid_rows
from dfmjax.fmaps import SixMaps
from dfmjax.zoomout import zoomout, zoomout_bijective

__all__ = ["RefineConfig", "SYMMETRIC_MODES", "CONSENSUS_KINDS", "P2P_SPEC", "PRESETS", "preset", "needed_maps",
           "feature_guides", "refine_six"]

SYMMETRIC_MODES = ("zoomout", "direct_then_self", "self_then_direct")
CONSENSUS_KINDS = ("direct", "symmetric", "self")  # what RefineConfig.pair_consensus may name
PARTNER = {"a": "b", "b": "a"}  # the other shape of the pair

# point map -> (functional map field, shape of C's source, shape of C's target);
# p2p_xy (one entry per vertex of x) comes from C_yx (docs/method.md §2)
P2P_SPEC = {
    "direct_ab": ("direct_nm", "b", "a"),
    "direct_ba": ("direct_mn", "a", "b"),
    "symmetric_ab": ("symmetric_nm", "b", "a"),
    "symmetric_ba": ("symmetric_mn", "a", "b"),
    "self_a": ("self_m", "a", "a"),
    "self_b": ("self_n", "b", "b"),
}


@dataclasses.dataclass(frozen=True)
class RefineConfig:
    """How :func:`refine_six` refines the maps (defaults: the paper's ZoomOut).

    Attributes:
      k_end: ZoomOut's final basis size.
      step: eigenfunctions added per iteration.
      involutive_self: keep the self maps involutions (symmetric ``C``) while refining.
      symmetric: ``"zoomout"`` (refine the symmetric maps on their own) or how to compose
        them from the refined direct and self maps (see the module docstring).
      n_samples: iterate on this many farthest-point samples per shape (0: every vertex).
      bijective: refine each map with its inverse (not with ``n_samples``).
      feature_weight: weight of the per-vertex features in ZoomOut's point-map steps (0:
        plain ZoomOut; > 0 needs ``features`` in :func:`refine_six`'s shapes).
      self_feature_weight: the same weight for the self maps only (``None``: ``feature_weight``).
      k_start: start ZoomOut from each map's leading ``k_start x k_start`` block (``None``:
        the whole network map; must not exceed the network's ``k``).
      pair_consensus: the map kinds (:data:`CONSENSUS_KINDS`) re-chosen as the medoid of
        the pair's routes (see the module docstring; with ``symmetric="zoomout"`` only).
    """

    k_end: int = 100
    step: int = 1
    involutive_self: bool = False
    symmetric: str = "zoomout"
    n_samples: int = 0
    bijective: bool = False
    feature_weight: float = 0.0
    self_feature_weight: Optional[float] = None
    k_start: Optional[int] = None
    pair_consensus: Tuple[str, ...] = ()

    def __post_init__(self):
        if self.symmetric not in SYMMETRIC_MODES:
            raise ValueError(f"symmetric must be one of {SYMMETRIC_MODES}, got {self.symmetric!r}")
        if self.k_end < 1 or self.step < 1 or self.n_samples < 0:
            raise ValueError(f"k_end and step must be >= 1 and n_samples >= 0, got {self}")
        if self.bijective and (self.n_samples or self.involutive_self):
            raise ValueError("bijective refinement runs on every vertex, without involutive_self")
        if self.feature_weight < 0 or (self.feature_weight and self.bijective):
            raise ValueError(f"feature_weight must be >= 0 and is not for bijective refinement, got {self}")
        if self.self_feature_weight is not None and (self.self_feature_weight < 0 or self.bijective):
            raise ValueError(f"self_feature_weight must be >= 0 and is not for bijective refinement, got {self}")
        if self.k_start is not None and not 1 <= self.k_start <= self.k_end:
            raise ValueError(f"k_start must be in [1, k_end], got {self}")
        if not set(self.pair_consensus) <= set(CONSENSUS_KINDS) or isinstance(self.pair_consensus, str):
            raise ValueError(f"pair_consensus names map kinds among {CONSENSUS_KINDS}, got {self}")
        if self.pair_consensus and self.symmetric != "zoomout":
            raise ValueError(f"pair_consensus re-chooses ZoomOut's symmetric maps; not with symmetric="
                             f"{self.symmetric!r}")

    def weight_of(self, name: str) -> float:
        """The feature weight of point map ``name`` (a key of :data:`P2P_SPEC`)."""
        if name.startswith("self") and self.self_feature_weight is not None:
            return float(self.self_feature_weight)
        return float(self.feature_weight)

    @property
    def guided(self) -> bool:
        """Whether any map is feature-guided (then :func:`refine_six` needs ``features``)."""
        return bool(self.feature_weight or self.self_feature_weight)

    def record(self) -> Dict:
        """The settings as result records store them: ``feature_weight``,
        ``self_feature_weight``, ``k_start`` and ``pair_consensus`` only when set, so that records written before
        the fields existed keep matching their settings."""
        d = dataclasses.asdict(self)
        if not d["feature_weight"]:
            del d["feature_weight"]
        if d["self_feature_weight"] is None:
            del d["self_feature_weight"]
        if d["k_start"] is None:
            del d["k_start"]
        if d["pair_consensus"]:
            d["pair_consensus"] = list(d["pair_consensus"])  # as JSON gives it back
        else:
            del d["pair_consensus"]
        return d


#: The named refinements every entry point offers (``--refinement``): ``paper`` (ZoomOut 30 -> 100,
#: one eigenfunction a step, each map on its own), ``fast`` (iterations on 2,000 farthest-point
#: samples, 5 eigenfunctions a step; within 1% of ``paper`` on validation), ``guided`` (the
#: refinement chosen on FAUST_r's validation split for the point-loss models: feature-guided ZoomOut,
#: 5 a step, guide weight 0.5, self maps 1.0 kept involutions, then the symmetric maps' pair
#: consensus; ``benchmarks/results/refine_point10k_pair.md``) and ``none`` (the network's maps).
PRESETS: Dict[str, Optional[RefineConfig]] = {
    "paper": RefineConfig(),
    "fast": RefineConfig(n_samples=2000, step=5),
    "guided": RefineConfig(step=5, feature_weight=0.5, self_feature_weight=1.0, involutive_self=True,
                           pair_consensus=("symmetric",)),
    "none": None,
}


def preset(name: str) -> Optional[RefineConfig]:
    """The :class:`RefineConfig` of a preset name of :data:`PRESETS` (``None`` for ``"none"``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown refinement {name!r}: expected one of {', '.join(PRESETS)}")
    return PRESETS[name]


def feature_guides(features, mass, mask, weight: float, k_end: int):
    """Per-vertex guides of feature-guided ZoomOut from a shape's features.

    Args:
      features: ``(n_pad, c)`` per-vertex features (``[Feat1, Feat2]`` concatenated).
      mass, mask: ``(n_pad,)`` vertex areas and padding mask (1 real, 0 padding).
      weight: the guides' weight against the spectral embedding.
      k_end: ZoomOut's final size: a unit-area shape's embedding row has squared norm about
        ``k_end`` (orthonormal eigenfunctions), so each of the ``c`` channels, scaled to unit
        area-weighted mean square, is multiplied by ``weight * sqrt(k_end / c)``.

    Returns:
      ``(n_pad, c)`` float32, zero on padding.
    """
    f = jnp.where(jnp.asarray(mask)[:, None] > 0, jnp.asarray(features, jnp.float32), 0.0)
    w = jnp.where(jnp.asarray(mask) > 0, jnp.asarray(mass, jnp.float32), 0.0)
    ms = (w[:, None] * f * f).sum(0) / jnp.maximum(w.sum(), 1e-12)
    return f * lax.rsqrt(ms + 1e-12) * (weight * (k_end / f.shape[1]) ** 0.5)


def needed_maps(which: Sequence[str], cfg: RefineConfig) -> List[str]:
    """The point maps to refine by ZoomOut for ``which`` (compositions need their parts)."""
    need = []
    for name in which:
        if name.startswith("self") and "self" in cfg.pair_consensus:
            x, y = name[-1], PARTNER[name[-1]]
            need += [name, f"direct_{x}{y}", f"symmetric_{x}{y}", f"direct_{y}{x}", f"symmetric_{y}{x}"]
        elif name.split("_")[0] in cfg.pair_consensus:
            x, y = name[-2], name[-1]
            need += [f"direct_{x}{y}", f"symmetric_{x}{y}", f"self_{x}", f"self_{y}"]
        elif name.startswith("symmetric") and cfg.symmetric != "zoomout":
            x, y = name[-2], name[-1]
            need += [f"direct_{x}{y}", f"self_{y}" if cfg.symmetric == "direct_then_self" else f"self_{x}"]
        else:
            need.append(name)
    return list(dict.fromkeys(need))


def _run_zoomout(name: str, maps: SixMaps, shapes, cfg: RefineConfig, kw) -> Dict[str, tuple]:
    """The ZoomOut behind point map ``name``: ``{point-map name: (C, p2p)}`` for every map the
    run produced (a bijective run on two shapes gives the ``_ab`` and ``_ba`` maps at once)."""
    field, src, tgt = P2P_SPEC[name]
    s, t = shapes[src], shapes[tgt]

    def start(f):  # the network map ZoomOut starts from, cut to k_start when set
        C = getattr(maps, f)
        if cfg.k_start is None:
            return C
        if cfg.k_start > C.shape[0]:
            raise ValueError(f"k_start={cfg.k_start} exceeds the network's {C.shape[0]} x {C.shape[1]} maps")
        return C[:cfg.k_start, :cfg.k_start]

    if cfg.bijective:
        kind = name.split("_")[0]
        if kind == "self":  # a self map and its inverse are the same map
            C = start(field)
            C_ab, _, p2p, _ = zoomout_bijective(C, C, s["evecs"], s["evecs"], s["mass"], s["mass"], k_end=cfg.k_end,
                                                step=cfg.step, mask_a=s["mask"], mask_b=s["mask"], **kw)
            return {name: (C_ab, p2p)}
        a, b = shapes["a"], shapes["b"]  # from C_mn (a -> b) and C_nm (b -> a)
        C_ab, C_ba, p2p_ba, p2p_ab = zoomout_bijective(
            start(f"{kind}_mn"), start(f"{kind}_nm"), a["evecs"], b["evecs"], a["mass"], b["mass"],
            k_end=cfg.k_end, step=cfg.step, mask_a=a["mask"], mask_b=b["mask"], **kw)
        return {f"{kind}_ab": (C_ba, p2p_ab), f"{kind}_ba": (C_ab, p2p_ba)}
    if cfg.n_samples:
        kw_s = {"samples_a": s["samples"], "samples_b": t["samples"], "mask_a": s["mask"]}
    else:
        kw_s = {"mass_b": t["mass"], "mask_a": s["mask"], "mask_b": t["mask"]}
    if cfg.weight_of(name):
        # C's source keeps its [F1, F2]; its target's halves are swapped unless the map is direct
        g_s, g_t = (feature_guides(x["features"], x["mass"], x["mask"], cfg.weight_of(name), cfg.k_end)
                    for x in (s, t))
        if not name.startswith("direct"):
            half = g_t.shape[1] // 2
            g_t = jnp.concatenate([g_t[:, half:], g_t[:, :half]], axis=1)
        kw_s.update(guide_a=g_s, guide_b=g_t)
    involutive = cfg.involutive_self and name.startswith("self")
    return {name: zoomout(start(field), s["evecs"], t["evecs"], k_end=cfg.k_end, step=cfg.step,
                          involutive=involutive, **kw_s, **kw)}


def _pair_consensus(out: Dict, which: Sequence[str], shapes, kinds: Sequence[str]) -> Dict:
    """The maps of ``which`` of the given kinds re-chosen as medoids of the pair's routes
    (``RefineConfig.pair_consensus``); ``out`` holds every map they need, ZoomOut's."""
    if any(shapes[s].get("xyz") is None for s in ("a", "b")):
        raise ValueError("pair_consensus needs the shapes' vertex positions (shapes[...]['xyz'])")
    new = dict(out)
    for name in which:
        kind = name.split("_")[0]
        if kind not in kinds:
            continue
        if kind == "self":  # x -> partner y -> back to x, the symmetric map on one leg of the way
            x, y = name[-1], PARTNER[name[-1]]
            cands = jnp.stack([out[name], out[f"direct_{y}{x}"][out[f"symmetric_{x}{y}"]],
                               out[f"symmetric_{y}{x}"][out[f"direct_{x}{y}"]]])
            new[name] = medoid_rows(cands, shapes[x]["xyz"])
            continue
        x, y = name[-2], name[-1]
        other = out[f"{'symmetric' if kind == 'direct' else 'direct'}_{x}{y}"]
        cands = jnp.stack([out[name], out[f"self_{y}"][other], other[out[f"self_{x}"]]])
        new[name] = medoid_rows(cands, shapes[y]["xyz"])
    return new


def refine_six(maps: SixMaps, shapes: Mapping[str, Mapping[str, jnp.ndarray]], which: Sequence[str],
               cfg: RefineConfig = RefineConfig(), chunk: Optional[int] = None, return_fmaps: bool = False,
               memo: Optional[dict] = None):
    """Refined point maps of a pair.

    Args:
      maps: the pair's six functional maps, M = a and N = b (each ``(k, k)``).
      shapes: ``{"a": {...}, "b": {...}}``, each with ``evecs (n_pad, K)`` (``K >= k_end``),
        ``mask (n_pad,)`` (1 real vertex, 0 padding), ``mass (n_pad,)`` vertex areas and,
        when ``cfg.n_samples``, ``samples (s,) int32`` vertex indices; when
        ``cfg.pair_consensus``, ``xyz (n_pad, 3)`` vertex positions; when
        ``cfg.feature_weight``, ``features (n_pad, 2 D)``, the shape's per-vertex
        ``[Feat1, Feat2]`` (:func:`dfmjax.model.shape_features`, concatenated).
      which: point-map names (keys of :data:`P2P_SPEC`).
      cfg: the refinement.
      memo: optional dict reused across calls on the SAME maps and shapes (e.g. several
        configs compared on one pair): a ZoomOut already run with the same settings is
        taken from it instead of being run again.

    Returns:
      ``{name: p2p (n_pad of its source shape,) int32}``; entries on padding are arbitrary.
      With ``return_fmaps``, also ``{name: C (k_end, k_end)}``, the refined functional map
      of every point map ZoomOut produced (compositions included through their parts).
    """
    kw = {} if chunk is None else {"chunk": int(chunk)}
    memo = {} if memo is None else memo  # also within one call: a bijective run yields two maps

    def key(name):  # involutive matters for self maps only, so direct maps are shared across it
        return (name, cfg.k_end, cfg.step, cfg.involutive_self and name.startswith("self"), cfg.n_samples,
                cfg.bijective, cfg.weight_of(name), cfg.k_start)

    needed = needed_maps(which, cfg)
    for name in needed:
        if key(name) not in memo:
            for produced, result in _run_zoomout(name, maps, shapes, cfg, kw).items():
                memo[key(produced)] = result
    fmaps = {name: memo[key(name)][0] for name in needed}
    out = {name: memo[key(name)][1] for name in needed}
    for name in which:
        if name.startswith("symmetric") and cfg.symmetric != "zoomout":
            x, y = name[-2], name[-1]
            direct = out[f"direct_{x}{y}"]
            if cfg.symmetric == "direct_then_self":
                out[name] = out[f"self_{y}"][direct]  # mirror of the image
            else:
                out[name] = direct[out[f"self_{x}"]]  # image of the mirror
    if cfg.pair_consensus:
        out = _pair_consensus(out, which, shapes, cfg.pair_consensus)
    p2p = {name: out[name] for name in which}
    return (p2p, fmaps) if return_fmaps else p2p
