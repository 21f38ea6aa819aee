"""The dual Siamese network: two feature extractors (separate weights, or one network and
its mirror image), six maps.

Functional throughout: parameters are a dict ``{"feat1": ..., "feat2": ...}`` of two
independent backbone parameter trees built by the same code (only ``"feat1"`` with
``ModelConfig.branches="mirror"``);
:func:`shape_descriptors` maps (parameters, one shape's inputs) to spectral
descriptors and :func:`pair_fmaps` maps two shapes to the six functional maps
of docs/method.md §3. Batching over pairs is ``jax.vmap`` of these by the caller.

A *shape record* (``dict[str, array]``) is the backbone's padded inputs plus

* ``"fm_evecs"``: ``(P, k) float32`` eigenvectors at the feature points
  (``Phi[vertex_idx]``, zero on padded rows),
* ``"fm_pinv"``: ``(k, P) float32`` their masked pseudo-inverse, precomputed once per
  shape (used instead of an SVD in every step when present),
* ``"fm_evals"``: ``(k,) float32`` eigenvalues (unit-area normalised shape).

Records are built by :func:`dfmjax.batching.shape_record` (re-exported here).
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any, Dict, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.batching import shape_record  # noqa: F401 - re-exported (the data layer builds records)
from dfmjax.errors import DfmError
from dfmjax.features import backbone_spec
from dfmjax.fmaps import SixMaps, project_with_pinv, six_fmaps, spectral_projection

__all__ = ["ModelConfig", "init_params", "shape_features", "shape_descriptors", "pair_fmaps", "shape_record"]


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Everything that defines the network and the functional-map layer.

    Attributes:
      backbone: ``"kpconv"`` or ``"diffusionnet"``.
      backbone_cfg: keyword arguments of the backbone's config dataclass.
      k: spectral basis size of the functional maps (paper: 30).
      lam: Laplacian-commutativity weight of the regularised solve (paper: 1e-3).
      branches: ``"independent"`` (the paper: Feat1 and Feat2 are two networks with
        their own weights) or ``"mirror"``: one network, and Feat2 is Feat1 *seen on the
        mirror image of the shape*. For DiffusionNet on intrinsic input (WKS) the only
        orientation-aware weights are the gradient rotations ``A_im``, and reversing a
        shape's orientation conjugates its tangent gradients, which is the same as
        negating ``A_im``: so Feat2 = Feat1 with ``A_im -> -A_im``, with no second
        pre-processing. Then for any orientation-reversing isometry S of a shape,
        ``Feat2(x) = Feat1(S x)``: the self map is orientation-reversing by construction,
        which is what lets the symmetric and self maps be learned without labels
        (:mod:`dfmjax.unsupervised`). Needs DiffusionNet with gradient rotations and
        input without xyz.
    """

    backbone: str = "diffusionnet"
    backbone_cfg: Tuple[Tuple[str, Any], ...] = ()
    k: int = 30
    lam: float = 1e-3
    branches: str = "independent"

    def __post_init__(self):
        if self.branches not in BRANCHES:
            raise DfmError(f"unknown branches {self.branches!r}: expected one of {', '.join(BRANCHES)}")
        if self.branches == "mirror":
            bc = self.backbone_config() if self.backbone == "diffusionnet" else None
            if bc is None or not (bc.gradient_features and bc.gradient_rotations) or "xyz" in bc.input or bc.point_cloud:
                raise DfmError("branches='mirror' needs the diffusionnet backbone with gradient features and "
                               "rotations, on a mesh, with intrinsic input (input='wks'); got "
                               f"{self.backbone} {dict(self.backbone_cfg)}")

    def backbone_module(self):
        return backbone_spec(self.backbone).module

    def backbone_config(self):
        """The backbone's config dataclass; ``("preset", name)`` starts from one of the
        backbone's registered presets (e.g. ``"cpu"``, ``"paper"``) and the other entries
        override it (:func:`dfmjax.features.register_backbone` declares both)."""
        spec = backbone_spec(self.backbone)
        cls = spec.config_class
        fields = dict(self.backbone_cfg)
        preset = fields.pop("preset", None)
        if preset is None:
            base = cls()
        elif preset in spec.presets:
            base = spec.presets[preset]
        else:
            raise DfmError(f"unknown {self.backbone} preset {preset!r}: expected one of {sorted(spec.presets)}")
        unknown = set(fields) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise DfmError(f"unknown {self.backbone} option(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(base, **fields)

    def to_json(self) -> str:
        d = dataclasses.asdict(self)
        d["backbone_cfg"] = dict(self.backbone_cfg)
        if d["branches"] == "independent":  # configs written before the field existed stay equal
            del d["branches"]
        return json.dumps(d, sort_keys=True)

    @staticmethod
    def from_json(s: str) -> "ModelConfig":
        d = json.loads(s)
        d["backbone_cfg"] = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in d["backbone_cfg"].items()))
        return ModelConfig(**d)


BRANCHES = ("independent", "mirror")


def mirror_params(p: Dict[str, Any]) -> Dict[str, Any]:
    """Feat1's parameters as Feat1 sees the mirror image: every ``grad_im`` leaf negated
    (see ``ModelConfig.branches``)."""
    def flip(path, x):
        return -x if any(getattr(k, "key", None) == "grad_im" for k in path) else x

    return jax.tree_util.tree_map_with_path(flip, p)


def _net(cfg: ModelConfig):
    return cfg.backbone_module().Backbone(cfg.backbone_config())


def _backbone_inputs(record: Dict[str, jax.Array]) -> Dict[str, jax.Array]:
    """The record without the functional-map entries (``fm_*``: evecs, pinv, evals, orient)."""
    return {k: v for k, v in record.items() if not k.startswith("fm_")}


def init_params(key: jax.Array, cfg: ModelConfig, record: Dict[str, np.ndarray]) -> Dict[str, Any]:
    """Initialise the two Siamese branches with independent keys (same code, separate weights)."""
    k1, k2 = jax.random.split(key)
    net = _net(cfg)
    x = jax.tree_util.tree_map(jnp.asarray, _backbone_inputs(record))
    init = jax.jit(net.init)  # compiled: eager Flax init is very slow on CPU
    if cfg.branches == "mirror":
        return {"feat1": init(k1, x)["params"]}
    return {"feat1": init(k1, x)["params"], "feat2": init(k2, x)["params"]}


def shape_features(params: Dict[str, Any], cfg: ModelConfig, record: Dict[str, jax.Array]):
    """Per-point descriptors ``(F1, F2)``, each ``(P, D)``, of one shape."""
    net = _net(cfg)
    x = _backbone_inputs(record)
    f1 = net.apply({"params": params["feat1"]}, x)
    p2 = mirror_params(params["feat1"]) if cfg.branches == "mirror" else params["feat2"]
    f2 = net.apply({"params": p2}, x)
    return f1, f2


def shape_descriptors(params: Dict[str, Any], cfg: ModelConfig, record: Dict[str, jax.Array]):
    """Spectral descriptors ``(F̂1, F̂2)``, each ``(k, D)``, of one shape."""
    return project_features(cfg, record, shape_features(params, cfg, record))


def project_features(cfg: ModelConfig, record: Dict[str, jax.Array], feats):
    """``(F̂1, F̂2)``, each ``(k, D)``: per-point features ``(F1, F2)`` (each ``(P, D)``)
    projected on the shape's first ``k`` eigenvectors."""
    f1, f2 = feats
    m = record["mask"]
    if "fm_pinv" in record:  # precomputed once per shape (dfmjax.batching.shape_record)
        pinv = record["fm_pinv"][: cfg.k]
        return project_with_pinv(f1, pinv, m), project_with_pinv(f2, pinv, m)
    ev = record["fm_evecs"][:, : cfg.k]
    return spectral_projection(f1, ev, m), spectral_projection(f2, ev, m)


def pair_fmaps(params, cfg: ModelConfig, rec_m, rec_n) -> SixMaps:
    """The six functional maps of a pair (M, N) (docs/method.md §3)."""
    return pair_fmaps_from_features(cfg, rec_m, rec_n, shape_features(params, cfg, rec_m),
                                    shape_features(params, cfg, rec_n))


def pair_fmaps_from_features(cfg: ModelConfig, rec_m, rec_n, feats_m, feats_n) -> SixMaps:
    """:func:`pair_fmaps` from the shapes' per-point features ``(F1, F2)`` and ``(G1, G2)``."""
    F1, F2 = project_features(cfg, rec_m, feats_m)
    G1, G2 = project_features(cfg, rec_n, feats_n)
    return six_fmaps(F1, F2, G1, G2, rec_m["fm_evals"][: cfg.k], rec_n["fm_evals"][: cfg.k], cfg.lam)
