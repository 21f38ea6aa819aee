"""Feature extractors (backbones) for the dual Siamese network, and their interface.

A backbone is a module that satisfies :class:`BackboneModule` and registers
itself with :func:`register_backbone` (its name, the module, its config
dataclass and its named presets); :func:`backbone_spec` finds it by name, so the
model, training, inference and evaluation code never look inside one.
``kpconv`` and ``diffusionnet`` register themselves when imported (this package
imports them on first request); a third backbone does the same from its own
module, which the user imports before naming it in a ``ModelConfig``.

Every backbone module offers the same things:

``preprocess(mesh, basis, cfg) -> dict[str, np.ndarray]``
    numpy/scipy, not differentiated, cached on disk by content. Unpadded
    arrays for one shape. It always contains

    * ``"xyz"``: ``(p, 3) float32`` positions of the *feature points* (the
      points where descriptors live: sub-sampled points for KPConv, the mesh
      vertices for DiffusionNet), in the mesh's own coordinates after
      :func:`dfmjax.mesh.normalize_area`-style scaling chosen by the backbone;
    * ``"vertex_idx"``: ``(p,) int32`` the mesh vertex each feature point sits
      on (its nearest vertex), used to restrict the eigenbasis for the
      spectral projection;
    * ``"vertex_to_point"``: ``(n,) int32`` for every mesh vertex, the
      nearest feature point (to carry descriptors to every vertex).

``sizes(inputs) -> dict[str, int]``
    the sizes of the padded axes of one shape's inputs (e.g. ``{"p": 2113,
    "e": 40000}``), so that a batch can be padded to their element-wise max.

``pad(inputs, sizes) -> dict[str, np.ndarray]``
    pad one shape's inputs to ``sizes`` (each at least ``sizes(inputs)``);
    adds ``"mask"``: ``(P,) float32``, 1 on real feature points, 0 on padding.
    Padded entries never change the outputs on real points.

``Backbone(cfg)``: a ``flax.linen.Module``
    ``__call__(inputs: dict[str, jax.Array]) -> (P, D) float32`` descriptors on
    the (padded) feature points of ONE shape, zero on padded rows. Batched with
    ``jax.vmap`` over shapes by the caller.

``augment(inputs, key, cfg) -> inputs`` (jax, pure)
    training-time data augmentation of one shape's (padded) inputs from a PRNG
    key: random rotation about the vertical (y) axis and small anisotropic
    scaling of ``xyz`` (and of whatever the backbone derives from it).
"""

from __future__ import annotations

import dataclasses
import importlib
import types
from typing import Any, Dict, Mapping, Protocol, Tuple, runtime_checkable

__all__ = ["BackboneModule", "BackboneSpec", "register_backbone", "backbone_spec", "backbone_names", "get_backbone"]


@runtime_checkable
class BackboneModule(Protocol):
    """What a backbone module provides (a module, or any object with these attributes)."""

    Backbone: type  # a flax.linen.Module class, constructed as ``Backbone(cfg)``

    def preprocess(self, mesh, basis, cfg) -> Dict[str, Any]: ...

    def sizes(self, inputs: Dict[str, Any]) -> Dict[str, int]: ...

    def pad(self, inputs: Dict[str, Any], sizes: Dict[str, int]) -> Dict[str, Any]: ...

    def augment(self, inputs: Dict[str, Any], key, cfg) -> Dict[str, Any]: ...


@dataclasses.dataclass(frozen=True)
class BackboneSpec:
    """A registered backbone.

    Attributes:
      name: the name a ``ModelConfig.backbone`` uses.
      module: the :class:`BackboneModule`.
      config_class: its frozen config dataclass (``ModelConfig.backbone_cfg`` holds
        keyword arguments of it).
      presets: named configurations (``("preset", name)`` in ``backbone_cfg``).
    """

    name: str
    module: Any
    config_class: type
    presets: Mapping[str, Any]


_REGISTRY: Dict[str, BackboneSpec] = {}
#: Built-in backbones, imported (and so registered) on first request.
_BUILTIN = {"kpconv": "dfmjax.features.kpconv", "diffusionnet": "dfmjax.features.diffusionnet"}


def register_backbone(name: str, module: Any, config_class: type, presets: Mapping[str, Any]) -> BackboneSpec:
    """Register a backbone under ``name`` (re-registering the same name replaces it).

    Raises:
      TypeError: ``module`` lacks part of :class:`BackboneModule`, ``config_class`` is not a
        dataclass, or a preset is not an instance of it.
    """
    if not isinstance(module, BackboneModule):
        missing = [m for m in ("Backbone", "preprocess", "sizes", "pad", "augment") if not hasattr(module, m)]
        raise TypeError(f"backbone {name!r}: {module!r} does not provide {', '.join(missing)}")
    if not dataclasses.is_dataclass(config_class):
        raise TypeError(f"backbone {name!r}: config class {config_class!r} is not a dataclass")
    bad = [k for k, v in presets.items() if not isinstance(v, config_class)]
    if bad:
        raise TypeError(f"backbone {name!r}: presets {bad} are not {config_class.__name__} instances")
    spec = BackboneSpec(name, module, config_class, types.MappingProxyType(dict(presets)))
    _REGISTRY[name] = spec
    return spec


def backbone_spec(name: str) -> BackboneSpec:
    """The registered backbone ``name`` (importing a built-in one on first use)."""
    if name not in _REGISTRY and name in _BUILTIN:
        importlib.import_module(_BUILTIN[name])
    if name not in _REGISTRY:
        from dfmjax.errors import DfmError

        raise DfmError(f"unknown backbone {name!r}: expected one of {', '.join(backbone_names())}")
    return _REGISTRY[name]


def backbone_names() -> Tuple[str, ...]:
    """Names of the built-in and registered backbones."""
    return tuple(sorted(set(_BUILTIN) | set(_REGISTRY)))


def get_backbone(name: str) -> Any:
    """The backbone module by name (``backbone_spec(name).module``)."""
    return backbone_spec(name).module
