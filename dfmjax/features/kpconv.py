"""KPConv feature extractor (Thomas et al. 2019) as adapted by GeomFmaps (Donati et al. 2020).

Backbone interface (see :mod:`dfmjax.features`): :func:`preprocess`,
:func:`sizes`, :func:`pad`, :class:`Backbone`, :func:`augment`, plus
:class:`KPConvConfig` and the two named configurations :data:`PAPER` and
:data:`CPU`.

The convolution itself and its kernel points are in :mod:`dfmjax.features.kpconv_ops`.

The network (GeomFmaps' KPConv segmentation architecture, ``L`` levels, first
width ``F``): level 0: ``simple(F)``, ``resnetb(2F)``; level ``l >= 1``:
``resnetb_strided(2^l F)`` then ``resnetb(2^(l+1) F)``; the decoder goes back
up with nearest up-sampling, concatenation of the encoder features of that
level (skip) and a ``unary`` block of width ``2^l F`` (level 0: ``out_dim``).
GeomFmaps used ``L = 5``, ``F = 128``, 128 output channels, 15 kernel points,
grid step 0.03, radius 2.5 steps, extent 1 step.

Normalisation: GeomFmaps used batch norm over all points of a batch. Here every
shape is processed on its own (``vmap`` over shapes), so the default is a
stateless masked *instance* norm: per-channel statistics over the shape's real
points at that level, learnt scale and offset. It needs no running averages,
is independent of padding and of point order, and behaves the same in training
and inference. ``norm="none"`` uses a learnt bias only.

Augmentation and precomputed neighbourhoods: GeomFmaps augments the points
before computing neighbourhoods. Here the pyramid (sub-sampling, neighbour
indices) is computed once per shape and cached, and :func:`augment` only
transforms the coordinates: a rotation about the vertical axis preserves all
distances, so the neighbour lists stay exact; the anisotropic scaling (factors
in [0.9, 1.1]) changes distances by at most 10%, so the lists are those of the
unscaled shape (a point near the radius may be kept or dropped differently
than a recomputation would) -- an accepted approximation that keeps the data
pipeline outside ``jit`` and cached. The optional jitter is added to level 0
only (coarser levels are barycentres, where raw-point noise averages out).
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Any, Dict, Optional, Sequence, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.errors import DfmError
from dfmjax.features import pyramid as _pyr
from dfmjax.features import register_backbone
from dfmjax.features.kpconv_ops import (  # noqa: F401 - re-exported: part of this backbone's API
    kernel_disposition,
    kernel_weights,
    kpconv,
    kpconv_apply,
    masked_max_pool,
    nearest_upsample,
)
from dfmjax.mesh import Mesh

__all__ = [
    "KPConvConfig",
    "PAPER",
    "CPU",
    "kernel_disposition",
    "kernel_points_for_level",
    "kernel_weights",
    "kpconv_apply",
    "kpconv",
    "masked_max_pool",
    "nearest_upsample",
    "MaskedNorm",
    "KPConvLayer",
    "UnaryBlock",
    "SimpleBlock",
    "ResnetBottleneckBlock",
    "NearestUpsample",
    "Backbone",
    "preprocess",
    "sizes",
    "padded_sizes",
    "pad",
    "augment",
    "calibrate",
    "init_params",
    "count_params",
]


# --------------------------------------------------------------------------- config


@dataclasses.dataclass(frozen=True)
class KPConvConfig:
    """KPConv backbone settings (hashable: usable as a static Flax attribute).

    Pyramid (pre-processing, part of the cache key):
      first_subsampling_dl: level-0 grid step on unit-area shapes (paper 0.03).
      num_levels: pyramid levels ``L`` (GeomFmaps: 5).
      conv_radius: neighbourhood radius in grid steps of the level (2.5).
      neighbor_limits: ``L`` neighbourhood sizes (``None``: keep all), from
        :func:`calibrate`.
      pool_limits: ``L - 1`` pooling-neighbourhood sizes.
      normalize_area: centre and scale every mesh to unit area first.

    Convolution:
      num_kernel_points: ``K`` (15).
      kp_extent: influence extent ``sigma`` in grid steps of the level (1.0).
      kernel_radius: mean kernel-point distance from the centre, in units of
        ``sigma`` (KPConv: 1.5).
      kernel_seed: seed of the kernel-point optimisation.

    Network:
      first_features: ``F``, the width of level 0 (GeomFmaps: 128).
      out_dim: ``D``, descriptor channels (GeomFmaps: 128).
      resnet_blocks: non-strided bottleneck blocks per level (1).
      input_features: ``"ones_xyz"`` (a constant 1 and the coordinates, as
        GeomFmaps) or ``"ones"``.
      norm: ``"instance"`` (masked per-shape) or ``"none"``.
      leaky_slope: negative slope of the leaky ReLU (0.2 in KPConv/TF).
      final_activation: norm + leaky ReLU on the last unary block (GeomFmaps:
        yes); ``False`` makes the last layer linear.

    Augmentation (:func:`augment`):
      up_axis: the vertical axis (FAUST_r: 1, y-up).
      augment_rotation: random rotation about ``up_axis``.
      scale_min, scale_max: anisotropic scaling range (0.9, 1.1).
      augment_noise: std of Gaussian jitter on level-0 points (0: none).
    """

    first_subsampling_dl: float = 0.03
    num_levels: int = 5
    conv_radius: float = 2.5
    neighbor_limits: Optional[Tuple[int, ...]] = None
    pool_limits: Optional[Tuple[int, ...]] = None
    normalize_area: bool = True
    num_kernel_points: int = 15
    kp_extent: float = 1.0
    kernel_radius: float = 1.5
    kernel_seed: int = 42
    first_features: int = 128
    out_dim: int = 128
    resnet_blocks: int = 1
    input_features: str = "ones_xyz"
    norm: str = "instance"
    leaky_slope: float = 0.2
    final_activation: bool = True
    up_axis: int = 1
    augment_rotation: bool = True
    scale_min: float = 0.9
    scale_max: float = 1.1
    augment_noise: float = 0.0

    def __post_init__(self):
        if self.num_levels < 1:
            raise DfmError(f"KPConvConfig: num_levels must be >= 1, got {self.num_levels}")
        if not self.first_subsampling_dl > 0:
            raise DfmError(f"KPConvConfig: first_subsampling_dl must be > 0, got {self.first_subsampling_dl}")
        for name, n in (("neighbor_limits", self.num_levels), ("pool_limits", self.num_levels - 1)):
            v = getattr(self, name)
            if v is not None:
                v = tuple(int(x) for x in v)
                object.__setattr__(self, name, v)
                if len(v) != n or min(v, default=1) < 1:
                    raise DfmError(f"KPConvConfig: {name} must hold {n} positive ints, got {v}")
        if self.input_features not in ("ones_xyz", "ones"):
            raise DfmError(f"KPConvConfig: input_features must be 'ones_xyz' or 'ones', got {self.input_features!r}")
        if self.norm not in ("instance", "none"):
            raise DfmError(f"KPConvConfig: norm must be 'instance' or 'none', got {self.norm!r}")
        if self.up_axis not in (0, 1, 2):
            raise DfmError(f"KPConvConfig: up_axis must be 0, 1 or 2, got {self.up_axis}")
        if self.first_features < 4 or self.out_dim < 1:
            raise DfmError("KPConvConfig: first_features must be >= 4 and out_dim >= 1")

    def replace(self, **changes) -> "KPConvConfig":
        return dataclasses.replace(self, **changes)

    @property
    def in_dim(self) -> int:
        return 4 if self.input_features == "ones_xyz" else 1

    def level_dl(self, level: int) -> float:
        """Grid step of ``level``: ``first_subsampling_dl * 2**level``."""
        return self.first_subsampling_dl * 2**level

    def pyramid_params(self) -> Dict[str, Any]:
        """The keyword arguments of :func:`dfmjax.features.pyramid.build_pyramid`."""
        return dict(
            first_dl=float(self.first_subsampling_dl),
            num_levels=int(self.num_levels),
            conv_radius=float(self.conv_radius),
            neighbor_limits=self.neighbor_limits,
            pool_limits=self.pool_limits,
            normalize=bool(self.normalize_area),
        )


# Neighbour limits: 0.8 quantile (KPConv's keep_ratio) of the neighbour counts over
# the 80 FAUST_r training shapes (tr_reg_000..079, vtx_5k), grid step 0.03, radius 2.5
# steps, from `calibrate` (benchmarks/bench_kpconv.py re-computes and records them).
_FAUST_NEIGHBOR_LIMITS = (32, 38, 37, 24, 16)
_FAUST_POOL_LIMITS = (31, 35, 36, 24)

#: GeomFmaps-size network: 5 levels, F = 128, D = 128, 15 kernel points.
PAPER = KPConvConfig(
    first_subsampling_dl=0.03,
    num_levels=5,
    neighbor_limits=_FAUST_NEIGHBOR_LIMITS,
    pool_limits=_FAUST_POOL_LIMITS,
    first_features=128,
    out_dim=128,
)

#: Narrower (F = 48), shallower (4 levels) network for a 2-core CPU, same descriptor
#: size: ~2.0M parameters; experiments/train.py runs 0.52 steps/s with it on the shared
#: 2-core machine (benchmarks/results/train_speed_kpconv.json); one step of 4 pairs 0.89 s
#: against the paper preset's 4.07 s (kpconv.json).
CPU = KPConvConfig(
    first_subsampling_dl=0.03,
    num_levels=4,
    neighbor_limits=_FAUST_NEIGHBOR_LIMITS[:4],
    pool_limits=_FAUST_POOL_LIMITS[:3],
    first_features=48,
    out_dim=128,
)


# --------------------------------------------------------------------------- kernel points

def kernel_points_for_level(cfg: KPConvConfig, level: int) -> np.ndarray:
    """Kernel points of ``level`` in shape units, ``(K, 3) float32``."""
    sigma = cfg.kp_extent * cfg.level_dl(level)
    return (kernel_disposition(cfg.num_kernel_points, cfg.kernel_seed) * cfg.kernel_radius * sigma).astype(
        np.float32
    )


# --------------------------------------------------------------------------- Flax blocks


_HE_UNIFORM = nn.initializers.variance_scaling(2.0, "fan_in", "uniform")


class MaskedNorm(nn.Module):
    """Per-shape (instance) normalisation over the real points, or a bias only.

    ``x``: ``(P, C)``; ``mask``: ``(P,)`` 1 on real points. Statistics use the
    real points only, so padding never changes real outputs.
    """

    kind: str = "instance"
    eps: float = 1e-5

    @nn.compact
    def __call__(self, x, mask):
        C = x.shape[-1]
        bias = self.param("bias", nn.initializers.zeros, (C,), jnp.float32)
        if self.kind == "none":
            return x + bias
        scale = self.param("scale", nn.initializers.ones, (C,), jnp.float32)
        m = mask[:, None].astype(x.dtype)
        n = jnp.maximum(jnp.sum(m), 1.0)
        mean = jnp.sum(x * m, axis=0) / n
        var = jnp.sum(jnp.square(x - mean) * m, axis=0) / n
        return (x - mean) * jax.lax.rsqrt(var + self.eps) * scale + bias


class KPConvLayer(nn.Module):
    """A KPConv with learnt ``(K, C_in, features)`` kernel on precomputed influences."""

    features: int
    num_kernel_points: int

    @nn.compact
    def __call__(self, x, weights_qhk, neighbors):
        C = x.shape[-1]
        K = self.num_kernel_points
        # He-uniform over the K * C_in inputs (KPConv-PyTorch also draws its kernels uniformly)
        init = nn.initializers.variance_scaling(2.0, "fan_in", "uniform", in_axis=(0, 1), out_axis=2)
        kernel = self.param("kernel", init, (K, C, self.features), jnp.float32)
        return kpconv_apply(weights_qhk, neighbors, x, kernel)


class UnaryBlock(nn.Module):
    """Point-wise linear layer + norm (+ leaky ReLU): KPConv's ``unary``."""

    features: int
    cfg: KPConvConfig
    activation: bool = True

    @nn.compact
    def __call__(self, x, mask):
        x = nn.Dense(self.features, use_bias=False, kernel_init=_HE_UNIFORM)(x)
        x = MaskedNorm(self.cfg.norm)(x, mask)
        return nn.leaky_relu(x, self.cfg.leaky_slope) if self.activation else x


class SimpleBlock(nn.Module):
    """KPConv + norm + leaky ReLU: KPConv's ``simple``."""

    features: int
    cfg: KPConvConfig

    @nn.compact
    def __call__(self, x, weights_qhk, neighbors, mask_q):
        x = KPConvLayer(self.features, self.cfg.num_kernel_points)(x, weights_qhk, neighbors)
        return nn.leaky_relu(MaskedNorm(self.cfg.norm)(x, mask_q), self.cfg.leaky_slope)


class ResnetBottleneckBlock(nn.Module):
    """KPConv's ``resnetb`` (and ``resnetb_strided`` with ``strided=True``).

    unary(features/4) -> KPConv(features/4) -> unary(features, linear), plus a
    shortcut (max-pooled over the pooling neighbourhood when strided; a linear
    unary when the widths differ), then leaky ReLU.

    Args (call):
      x: ``(S, C)`` features of the support level.
      weights_qhk, neighbors: influences and indices of the convolution (the
        level's neighbourhoods, or the pooling neighbourhoods when strided).
      mask_s: ``(S,)`` mask of the support level; mask_q: ``(Q,)`` of the queries.
    """

    features: int
    cfg: KPConvConfig
    strided: bool = False

    @nn.compact
    def __call__(self, x, weights_qhk, neighbors, mask_s, mask_q):
        cfg = self.cfg
        mid = max(self.features // 4, 1)
        h = UnaryBlock(mid, cfg)(x, mask_s)
        h = KPConvLayer(mid, cfg.num_kernel_points)(h, weights_qhk, neighbors)
        h = nn.leaky_relu(MaskedNorm(cfg.norm)(h, mask_q), cfg.leaky_slope)
        h = UnaryBlock(self.features, cfg, activation=False)(h, mask_q)
        sc = masked_max_pool(x, neighbors) if self.strided else x
        if sc.shape[-1] != self.features:
            sc = UnaryBlock(self.features, cfg, activation=False)(sc, mask_q)
        return nn.leaky_relu(h + sc, cfg.leaky_slope)


class NearestUpsample(nn.Module):
    """Nearest up-sampling (no parameters): ``(P_coarse, C) -> (P_fine, C)``.

    ``upsamples``: ``(P_fine,) int32``, each fine point's nearest coarse point
    (the shadow index ``P_coarse`` gives zeros).
    """

    @nn.compact
    def __call__(self, x, upsamples):
        return nearest_upsample(x, upsamples)


def _levels(inputs: Dict[str, jax.Array], L: int):
    pts = [inputs["xyz"]] + [inputs[f"points_{l}"] for l in range(1, L)]
    masks = [inputs["mask"]] + [inputs[f"mask_{l}"] for l in range(1, L)]
    return pts, masks


class Backbone(nn.Module):
    """GeomFmaps' KPConv encoder-decoder on ONE shape's padded pyramid.

    ``__call__(inputs) -> (P, out_dim) float32`` descriptors on the level-0
    points, zero on padded rows. ``inputs`` is :func:`pad`'s output (as jax or
    numpy arrays); batch over shapes with ``jax.vmap``. Built from a config,
    initialised from a key: ``Backbone(cfg).init(key, inputs)``.
    """

    cfg: KPConvConfig

    @nn.compact
    def __call__(self, inputs: Dict[str, jax.Array]) -> jax.Array:
        cfg = self.cfg
        L = cfg.num_levels
        if _pyr.num_levels_of(inputs) != L:
            raise DfmError(f"inputs hold {_pyr.num_levels_of(inputs)} pyramid levels, the config expects {L}")
        pts, masks = _levels(inputs, L)
        pts = [jnp.asarray(p, jnp.float32) for p in pts]
        masks = [jnp.asarray(m, jnp.float32) for m in masks]
        F = cfg.first_features

        def geom(q, s, nbr, level):
            kp = jnp.asarray(kernel_points_for_level(cfg, level))
            return kernel_weights(q, s, nbr, kp, cfg.kp_extent * cfg.level_dl(level))

        x = jnp.ones((pts[0].shape[0], 1), jnp.float32)
        if cfg.input_features == "ones_xyz":
            x = jnp.concatenate([x, pts[0]], axis=1)
        x = x * masks[0][:, None]

        skips = []
        for l in range(L):
            nbr = inputs[f"neighbors_{l}"]
            w = geom(pts[l], pts[l], nbr, l)
            if l == 0:
                x = SimpleBlock(F, cfg, name="simple_0")(x, w, nbr, masks[0])
            else:
                pool = inputs[f"pools_{l - 1}"]
                wp = geom(pts[l], pts[l - 1], pool, l - 1)
                x = ResnetBottleneckBlock(F * 2**l, cfg, strided=True, name=f"strided_{l}")(
                    x, wp, pool, masks[l - 1], masks[l]
                )
            for b in range(cfg.resnet_blocks):
                x = ResnetBottleneckBlock(F * 2 ** (l + 1), cfg, name=f"resnetb_{l}_{b}")(
                    x, w, nbr, masks[l], masks[l]
                )
            skips.append(x)

        for l in range(L - 2, -1, -1):
            x = NearestUpsample(name=f"upsample_{l}")(x, inputs[f"upsamples_{l}"])
            x = jnp.concatenate([x, skips[l]], axis=1)
            last = l == 0
            x = UnaryBlock(
                cfg.out_dim if last else F * 2**l,
                cfg,
                activation=(cfg.final_activation or not last),
                name=f"unary_up_{l}",
            )(x, masks[l])
        if L == 1:
            x = UnaryBlock(cfg.out_dim, cfg, activation=cfg.final_activation, name="unary_up_0")(x, masks[0])
        return x * masks[0][:, None]


# --------------------------------------------------------------------------- interface


def preprocess(mesh: Mesh, basis: Any = None, cfg: KPConvConfig = PAPER, use_cache: bool = True) -> Dict[str, np.ndarray]:
    """The KPConv pyramid of one mesh (numpy, unpadded, cached on disk by content).

    ``basis`` is not used (the interface passes it to every backbone). Keys:
    see :mod:`dfmjax.features.pyramid` (``xyz`` are the level-0 grid
    sub-sampled points of the unit-area, centred mesh; ``vertex_idx`` their
    nearest vertices; ``vertex_to_point`` every vertex's nearest point).
    """
    return _pyr.cached_pyramid(mesh, use_cache=use_cache, **cfg.pyramid_params())


def sizes(inputs: Dict[str, np.ndarray]) -> Dict[str, int]:
    """Sizes of the paddable axes (``p``, ``p1``.., ``h0``.., ``g0``.., ``n``)."""
    return _pyr.pyramid_sizes(inputs)


def _is_width(key: str) -> bool:
    return len(key) > 1 and key[0] in "hg" and key[1:].isdigit()


def padded_sizes(sizes_list: Sequence[Dict[str, int]], quantum: int = 256) -> Dict[str, int]:
    """Common padded sizes of several shapes' pyramids.

    Point counts (``p``, ``p1``.., ``n``) are rounded up to multiples of ``quantum`` (few
    distinct sizes, few compilations). Neighbourhood and pooling widths (``h0``..,
    ``g0``..) are not counts of points: they take the largest width among the shapes, which
    with calibrated ``neighbor_limits`` / ``pool_limits`` is exactly the limit (every row has
    that many columns), never a bucket: the convolution's cost grows linearly in them (a
    width of 256 instead of 38 costs 7x, with identical outputs).
    """
    keys = set().union(*[s.keys() for s in sizes_list])
    out = {}
    for key in sorted(keys):
        m = max(int(s.get(key, 0)) for s in sizes_list)
        out[key] = m if _is_width(key) else int(-(-m // quantum) * quantum)
    return out


def pad(inputs: Dict[str, np.ndarray], sizes: Dict[str, int]) -> Dict[str, np.ndarray]:
    """Pad to ``sizes``; adds ``mask`` ``(P,)`` and ``mask_l`` ``(P_l,)`` (see :func:`pyramid.pad_pyramid`)."""
    return _pyr.pad_pyramid(inputs, sizes)


def _rotation_about(axis: int, theta: jax.Array) -> jax.Array:
    c, s = jnp.cos(theta), jnp.sin(theta)
    i, j = [a for a in range(3) if a != axis]
    R = jnp.eye(3, dtype=jnp.float32)
    R = R.at[i, i].set(c).at[j, j].set(c).at[i, j].set(-s).at[j, i].set(s)
    return R


def augment(inputs: Dict[str, jax.Array], key: jax.Array, cfg: KPConvConfig) -> Dict[str, jax.Array]:
    """Training-time augmentation of one shape's padded inputs (pure, jax).

    Every level's coordinates ``x`` become ``(R x) * s``: ``R`` a uniformly
    random rotation about ``cfg.up_axis`` (if ``augment_rotation``), ``s`` three
    independent scale factors in ``[scale_min, scale_max]``; then Gaussian
    jitter of std ``augment_noise`` on the level-0 points. Neighbour indices
    are kept (see the module docstring for why that is valid).
    """
    k_rot, k_scale, k_noise = jax.random.split(key, 3)
    theta = jax.random.uniform(k_rot, (), jnp.float32, 0.0, 2.0 * jnp.pi)
    R = _rotation_about(cfg.up_axis, theta) if cfg.augment_rotation else jnp.eye(3, dtype=jnp.float32)
    s = jax.random.uniform(k_scale, (3,), jnp.float32, cfg.scale_min, cfg.scale_max)
    T = R.T * s[None, :]  # x @ T == (R x) * s
    out = dict(inputs)
    L = _pyr.num_levels_of(inputs)
    for k in ["xyz"] + [f"points_{l}" for l in range(1, L)]:
        out[k] = jnp.asarray(inputs[k], jnp.float32) @ T
    if cfg.augment_noise > 0:
        noise = cfg.augment_noise * jax.random.normal(k_noise, out["xyz"].shape, jnp.float32)
        mask = jnp.asarray(inputs["mask"], jnp.float32)[:, None] if "mask" in inputs else 1.0
        out["xyz"] = out["xyz"] + noise * mask
    return out


def calibrate(meshes: Sequence[Mesh], cfg: KPConvConfig, keep_ratio: float = 0.8) -> KPConvConfig:
    """``cfg`` with neighbour and pooling limits calibrated on ``meshes`` (KPConv's rule).

    The limit of each level is the ``keep_ratio`` quantile of the neighbour
    counts over all points of all meshes (see :func:`pyramid.calibrate_limits`).
    """
    nl, pl = _pyr.calibrate_limits(
        meshes,
        first_dl=cfg.first_subsampling_dl,
        num_levels=cfg.num_levels,
        conv_radius=cfg.conv_radius,
        keep_ratio=keep_ratio,
        normalize=cfg.normalize_area,
    )
    return cfg.replace(neighbor_limits=nl, pool_limits=pl if cfg.num_levels > 1 else ())


def init_params(cfg: KPConvConfig, key: jax.Array, inputs: Dict[str, Any]):
    """Parameters of ``Backbone(cfg)`` for one shape's padded ``inputs`` (a pytree)."""
    return Backbone(cfg).init(key, {k: jnp.asarray(v) for k, v in inputs.items()})


def count_params(params) -> int:
    """Total number of scalars in a parameter pytree."""
    return int(sum(np.prod(np.shape(x)) for x in jax.tree_util.tree_leaves(params)))


register_backbone("kpconv", sys.modules[__name__], KPConvConfig, {"paper": PAPER, "cpu": CPU})
