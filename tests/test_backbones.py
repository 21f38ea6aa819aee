"""The backbone interface: a Protocol, a registry that the built-ins and a third backbone use."""

import dataclasses
import types

import numpy as np
import pytest

from dfmjax.errors import DfmError
from dfmjax.features import BackboneModule, backbone_names, backbone_spec, get_backbone, register_backbone
from dfmjax.model import ModelConfig


def test_builtins_implement_the_protocol_and_declare_their_presets():
    from dfmjax.features import diffusionnet as D
    from dfmjax.features import kpconv as K

    for name, mod, cls, presets in (("kpconv", K, K.KPConvConfig, {"paper", "cpu"}),
                                    ("diffusionnet", D, D.DiffusionNetConfig, {"cpu", "cpu_large", "full"})):
        spec = backbone_spec(name)
        assert isinstance(mod, BackboneModule) and spec.module is mod and get_backbone(name) is mod
        assert spec.config_class is cls and set(spec.presets) == presets
        for p in presets:
            assert ModelConfig(name, (("preset", p),)).backbone_config() == spec.presets[p]
    assert ModelConfig("kpconv", (("preset", "cpu"), ("out_dim", 7))).backbone_config().out_dim == 7
    assert {"kpconv", "diffusionnet"} <= set(backbone_names())


def test_unknown_backbone_preset_and_option_are_clear_errors():
    with pytest.raises(DfmError, match="unknown backbone 'nope'"):
        ModelConfig("nope").backbone_config()
    with pytest.raises(DfmError, match="preset 'huge'.*cpu"):
        ModelConfig("diffusionnet", (("preset", "huge"),)).backbone_config()
    with pytest.raises(DfmError, match="option.*colour"):
        ModelConfig("diffusionnet", (("colour", 1),)).backbone_config()


@dataclasses.dataclass(frozen=True)
class ToyConfig:
    width: int = 4
    scale: float = 1.0


def _toy_module():
    import flax.linen as nn

    class Backbone(nn.Module):
        cfg: ToyConfig

        @nn.compact
        def __call__(self, inputs):
            return nn.Dense(self.cfg.width)(inputs["xyz"] * self.cfg.scale) * inputs["mask"][:, None]

    def preprocess(mesh, basis, cfg):
        n = mesh.n_vertices
        return {"xyz": mesh.vertices.astype(np.float32), "vertex_idx": np.arange(n, dtype=np.int32),
                "vertex_to_point": np.arange(n, dtype=np.int32)}

    def sizes(inputs):
        return {"p": len(inputs["xyz"])}

    def pad(inputs, sizes):
        p, P = len(inputs["xyz"]), sizes["p"]
        return {"xyz": np.pad(inputs["xyz"], ((0, P - p), (0, 0))),
                "vertex_idx": np.pad(inputs["vertex_idx"], (0, P - p)),
                "vertex_to_point": inputs["vertex_to_point"],
                "mask": (np.arange(P) < p).astype(np.float32)}

    def augment(inputs, key, cfg):
        return inputs

    return types.SimpleNamespace(Backbone=Backbone, preprocess=preprocess, sizes=sizes, pad=pad, augment=augment)


def test_a_third_backbone_registers_and_runs_through_the_model():
    import jax

    from dfmjax.model import init_params, pair_fmaps, shape_record
    from dfmjax.spectral import laplacian_basis
    from dfmjax.mesh import Mesh
    import trimesh

    mod = _toy_module()
    register_backbone("toy", mod, ToyConfig, {"small": ToyConfig(width=3)})
    cfg = ModelConfig("toy", (("preset", "small"), ("scale", 2.0)), k=6)
    assert cfg.backbone_config() == ToyConfig(width=3, scale=2.0) and cfg.backbone_module() is mod
    ico = trimesh.creation.icosphere(subdivisions=2)
    mesh = Mesh(ico.vertices, ico.faces, "ico")
    basis = laplacian_basis(mesh, 10, use_cache=False)
    inp = mod.pad(mod.preprocess(mesh, basis, cfg.backbone_config()), {"p": mesh.n_vertices + 6})
    rec = shape_record(inp, basis.evecs, basis.evals, cfg.k)
    params = init_params(jax.random.PRNGKey(0), cfg, rec)
    maps = pair_fmaps(params, cfg, rec, rec)
    assert maps.direct_mn.shape == (6, 6) and np.isfinite(np.asarray(maps.direct_mn)).all()


def test_registration_checks_the_interface():
    mod = _toy_module()
    del mod.pad
    with pytest.raises(TypeError, match="pad"):
        register_backbone("broken", mod, ToyConfig, {})
    with pytest.raises(TypeError, match="presets"):
        register_backbone("broken", _toy_module(), ToyConfig, {"x": object()})
