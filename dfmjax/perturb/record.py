"""The record every perturbation returns: :class:`Perturbed` (immutable), and its flat array form."""

from __future__ import annotations

import dataclasses
import types
from typing import Dict, Mapping

import numpy as np

from dfmjax.mesh import Mesh

__all__ = ["Perturbed"]


def _frozen(a: np.ndarray, dtype) -> np.ndarray:
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Perturbed:
    """The result of one perturbation (immutable).

    Attributes:
      mesh: the perturbed mesh, in the input's scale and position.
      landmarks: ``{key: (K_key,) int64}`` carried landmarks of the kept rows,
        0-based indices into ``mesh``'s vertices.
      kept: ``{key: (L_key,) bool}`` which input rows survived (``K_key = kept.sum()``).
      distortion: mean two-sided surface distance to the input, in units of
        ``sqrt(input area)`` (see :func:`surface_deviation`).
      p2p_to_input: ``(n_new,) int64`` point map from the perturbed mesh to the
        input mesh: for each new vertex the input vertex it came from (noise,
        holes, shortcut) or the input vertex nearest to it on the input surface
        (sampling).
      kind, level: what was done.
      params: the drawn/used parameters (centres, radii, sigma, ...), for logs.
    """

    mesh: Mesh
    landmarks: Mapping[str, np.ndarray]
    kept: Mapping[str, np.ndarray]
    distortion: float
    p2p_to_input: np.ndarray
    kind: str
    level: int
    params: Mapping[str, object]

    def __post_init__(self):
        object.__setattr__(
            self, "landmarks", types.MappingProxyType({k: _frozen(v, np.int64) for k, v in self.landmarks.items()})
        )
        object.__setattr__(self, "kept", types.MappingProxyType({k: _frozen(v, bool) for k, v in self.kept.items()}))
        object.__setattr__(self, "p2p_to_input", _frozen(self.p2p_to_input, np.int64))
        object.__setattr__(self, "params", types.MappingProxyType(dict(self.params)))
        object.__setattr__(self, "distortion", float(self.distortion))

    def full_landmarks(self, key: str, fill: int = -1) -> np.ndarray:
        """``(L,) int64``: carried landmark of every input row, ``fill`` where dropped."""
        out = np.full(self.kept[key].shape, fill, dtype=np.int64)
        out[self.kept[key]] = self.landmarks[key]
        return out

    def to_arrays(self) -> Dict[str, np.ndarray]:
        """A flat ``{name: array}`` form (for ``.npz`` files and :func:`dfmjax.cache.cached_arrays`)."""
        out = {
            "vertices": self.mesh.vertices,
            "faces": self.mesh.faces,
            "name": np.array(self.mesh.name),
            "distortion": np.array(self.distortion),
            "p2p_to_input": self.p2p_to_input,
            "kind": np.array(self.kind),
            "level": np.array(self.level),
        }
        for k in self.landmarks:
            out[f"landmarks/{k}"] = self.landmarks[k]
            out[f"kept/{k}"] = self.kept[k]
        for k, v in self.params.items():
            out[f"params/{k}"] = np.asarray(v)
        return out

    @staticmethod
    def from_arrays(arrays: Mapping[str, np.ndarray]) -> "Perturbed":
        """Inverse of :meth:`to_arrays` (parameters come back as arrays/0-d arrays)."""
        def sub(prefix):
            return {k[len(prefix):]: arrays[k] for k in arrays if k.startswith(prefix)}

        params = {k: (v.item() if np.ndim(v) == 0 else v) for k, v in sub("params/").items()}
        return Perturbed(
            Mesh(arrays["vertices"], arrays["faces"], str(arrays["name"])),
            sub("landmarks/"),
            sub("kept/"),
            float(arrays["distortion"]),
            arrays["p2p_to_input"],
            str(arrays["kind"]),
            int(arrays["level"]),
            params,
        )

    def __repr__(self) -> str:
        kept = {k: f"{int(v.sum())}/{v.size}" for k, v in self.kept.items()}
        return (
            f"Perturbed(kind={self.kind!r}, level={self.level}, mesh={self.mesh!r}, "
            f"kept={kept}, distortion={self.distortion:.4g})"
        )
