"""The dual Siamese network: two feature extractors with separate weights, six maps.

Functional throughout: parameters are a dict ``{"feat1": ..., "feat2": ...}``
of two independent backbone parameter trees built by the same code;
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
    """

    backbone: str = "diffusionnet"
    backbone_cfg: Tuple[Tuple[str, Any], ...] = ()
    k: int = 30
    lam: float = 1e-3

    def backbone_module(self):
        return backbone_spec(self.backbone).module

    def backbone_config(self):
        """The backbone's config dataclass; ``("preset", name)`` starts from one of the
        backbone's registered presets (e.g. ``"cpu"``, ``"paper"``) and the other entries
        override it (:func:`dfmjax.features.register_backbone` declares both)."""
        from dfmjax.errors import DfmError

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
        return json.dumps(d, sort_keys=True)

    @staticmethod
    def from_json(s: str) -> "ModelConfig":
        d = json.loads(s)
        d["backbone_cfg"] = tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in d["backbone_cfg"].items()))
        return ModelConfig(**d)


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
    return {"feat1": init(k1, x)["params"], "feat2": init(k2, x)["params"]}


def shape_features(params: Dict[str, Any], cfg: ModelConfig, record: Dict[str, jax.Array]):
    """Per-point descriptors ``(F1, F2)``, each ``(P, D)``, of one shape."""
    net = _net(cfg)
    x = _backbone_inputs(record)
    f1 = net.apply({"params": params["feat1"]}, x)
    f2 = net.apply({"params": params["feat2"]}, x)
    return f1, f2


def shape_descriptors(params: Dict[str, Any], cfg: ModelConfig, record: Dict[str, jax.Array]):
    """Spectral descriptors ``(F̂1, F̂2)``, each ``(k, D)``, of one shape."""
    f1, f2 = shape_features(params, cfg, record)
    m = record["mask"]
    if "fm_pinv" in record:  # precomputed once per shape (dfmjax.batching.shape_record)
        pinv = record["fm_pinv"][: cfg.k]
        return project_with_pinv(f1, pinv, m), project_with_pinv(f2, pinv, m)
    ev = record["fm_evecs"][:, : cfg.k]
    return spectral_projection(f1, ev, m), spectral_projection(f2, ev, m)


def pair_fmaps(params, cfg: ModelConfig, rec_m, rec_n) -> SixMaps:
    """The six functional maps of a pair (M, N) (docs/method.md §3)."""
    F1, F2 = shape_descriptors(params, cfg, rec_m)
    G1, G2 = shape_descriptors(params, cfg, rec_n)
    return six_fmaps(F1, F2, G1, G2, rec_m["fm_evals"][: cfg.k], rec_n["fm_evals"][: cfg.k], cfg.lam)
