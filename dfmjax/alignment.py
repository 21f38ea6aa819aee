"""Test-time rotation search: turn a shape into the frame an xyz model was trained in, with no labels.

A network whose input holds the coordinates (``input="xyz"``) only works on shapes posed
the way its training shapes were: the shipped xyz model gives 3.0 on FAUST_r and 48 on the
same shapes under random rotations (``benchmarks/results/generalisation.md``). This module
finds, for each shape, the rotation ``R`` that brings it into a *reference* shape's frame
(any shape oriented like the training set, e.g. a training shape), scored by the model
itself: the unsupervised loss of :mod:`dfmjax.unsupervised` (bijectivity, orthogonality,
involution, consistency, orientation, coupling) of the pair (rotated shape, reference).
Nothing reads a correspondence file.

Search (:func:`search_rotation`), for a shape X and the reference Y:

1. **Global**: the 24 rotations that carry X's principal axes onto Y's
   (``F_Y^T P F_X`` for the 24 proper signed permutations ``P``; ``F`` the right-handed
   principal frame, axes by decreasing variance), plus the identity: 25 candidates.
2. **Local**: rounds of 24 random perturbations ``exp([w]) R`` of the best rotation so
   far, ``|w|`` uniform in ``[0, step]`` for each step of ``AlignConfig.rounds_deg``, plus
   the best itself (so the loss never increases).

Every round scores 25 candidates in one jitted call (``lax.map`` over the candidates; one
compilation per padded shape size). Only the ``xyz`` input of the record changes: the
spectral basis, the orientation tensor and DiffusionNet's tangent-frame operators do not
depend on a rotation (the same fact the training augmentation relies on).

>>> from dfmjax.alignment import AlignConfig, align_meshes, rotate_mesh
>>> found = align_meshes(cfg.model, params, [mesh_x], reference=mesh_y)
>>> aligned = rotate_mesh(mesh_x, found[0].rotation)

Convention: ``rotate_mesh(mesh, R)`` is ``v -> (v - c) R^T + c`` about the vertex
centroid ``c`` (as :func:`dfmjax.stress_sets.rotate`), so ``R`` undoes a stress rotation
``Q`` when ``R = Q^T``.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import sys
from typing import Any, Dict, List, NamedTuple, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.batching import bank_from_meshes
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh
from dfmjax.model import shape_features
from dfmjax.unsupervised import UnsupervisedConfig, orientation_tensor, pair_terms, weighted_total

__all__ = ["AlignConfig", "Alignment", "signed_permutations", "principal_frame", "global_candidates",
           "local_candidates", "rotation_angle_deg", "rotate_mesh", "search_rotation", "align_meshes", "RotatedDataset"]

N_CANDIDATES = 25  # candidates per round: 24 + the identity (global) or the best so far (local)


@dataclasses.dataclass(frozen=True)
class AlignConfig:
    """A rotation search.

    Attributes:
      rounds_deg: the perturbation radius of each local round, in degrees (``()``: the
        global round only). The default was set before any run: two rounds at each of
        20, 10, 5 and 2.5 degrees (the principal frames of two people in different
        poses differ by some degrees). Kept after the validation check
        (``benchmarks/results/alignment_val.md``, FAUST_r's rotated validation shapes,
        raw direct error): none 32.90, global round only 3.13, with the local rounds 3.03,
        the true inverse rotations 3.04.
      loss_cfg: ``(name, value)`` options of :class:`dfmjax.unsupervised.UnsupervisedConfig`.
      seed: seed of the perturbations and of the coupling term's point samples.
    """

    rounds_deg: Tuple[float, ...] = (20.0, 20.0, 10.0, 10.0, 5.0, 5.0, 2.5, 2.5)
    loss_cfg: Tuple[Tuple[str, Any], ...] = ()
    seed: int = 0

    def __post_init__(self):
        rounds = tuple(float(r) for r in self.rounds_deg)
        if not all(np.isfinite(r) and 0 < r <= 180 for r in rounds):
            raise DfmError(f"bad alignment config (AlignConfig.rounds_deg): {self.rounds_deg!r}: "
                           "each radius must be in (0, 180] degrees")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise DfmError(f"bad alignment config (AlignConfig.seed): {self.seed!r} must be an integer >= 0")
        object.__setattr__(self, "rounds_deg", rounds)
        object.__setattr__(self, "loss_cfg", tuple(sorted(tuple(x) for x in self.loss_cfg)))


class Alignment(NamedTuple):
    """The rotation found for one shape.

    ``rotation (3, 3) float64`` (apply with :func:`rotate_mesh`); ``loss``: the
    unsupervised loss against the reference after rotating; ``loss_identity``: before;
    ``losses``: the best loss after the global round and after each local round."""

    rotation: np.ndarray
    loss: float
    loss_identity: float
    losses: Tuple[float, ...]


def signed_permutations() -> np.ndarray:
    """``(24, 3, 3) float64``: the signed permutation matrices of determinant +1
    (the rotations of the cube)."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            p = np.zeros((3, 3))
            p[np.arange(3), perm] = signs
            if np.linalg.det(p) > 0:
                out.append(p)
    return np.stack(out)


def principal_frame(xyz: np.ndarray) -> np.ndarray:
    """``(3, 3)``: rows are the principal axes of the points ``xyz (n, 3)`` by decreasing
    variance, the third sign chosen so that the frame is right-handed (det +1)."""
    y = np.asarray(xyz, np.float64)
    y = y - y.mean(0)
    _, vecs = np.linalg.eigh(y.T @ y)
    frame = vecs[:, ::-1].T.copy()
    if np.linalg.det(frame) < 0:
        frame[2] *= -1.0
    return frame


def global_candidates(xyz: np.ndarray, ref_xyz: np.ndarray) -> np.ndarray:
    """``(25, 3, 3)``: the 24 rotations carrying the principal axes of ``xyz (n, 3)`` onto
    those of ``ref_xyz (m, 3)`` (up to the axes' order and signs), then the identity."""
    f_x, f_y = principal_frame(xyz), principal_frame(ref_xyz)
    cands = np.einsum("ji,cjk,kl->cil", f_y, signed_permutations(), f_x)
    return np.concatenate([cands, np.eye(3)[None]])


def _exp_so3(w: np.ndarray) -> np.ndarray:
    """Rodrigues: ``(c, 3)`` rotation vectors to ``(c, 3, 3)`` rotations."""
    theta = np.linalg.norm(w, axis=1)[:, None, None]
    k = np.zeros((len(w), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    k = k - np.transpose(k, (0, 2, 1))
    safe = np.where(theta > 1e-12, theta, 1.0)
    k = k / safe
    return np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * (k @ k)


def local_candidates(rotation: np.ndarray, radius_deg: float, rng: np.random.Generator) -> np.ndarray:
    """``(25, 3, 3)``: ``rotation`` itself, then 24 perturbations ``exp([w]) rotation`` with
    ``w`` a uniformly random direction times an angle uniform in ``[0, radius_deg]``."""
    d = rng.normal(size=(N_CANDIDATES - 1, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    w = d * np.radians(radius_deg) * rng.uniform(size=(N_CANDIDATES - 1, 1))
    return np.concatenate([rotation[None], _exp_so3(w) @ rotation])


def rotation_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle, in degrees, of the rotation ``a b^T`` between two ``(3, 3)`` rotations."""
    c = (np.trace(np.asarray(a) @ np.asarray(b).T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotate_mesh(mesh: Mesh, rotation: np.ndarray) -> Mesh:
    """``mesh`` rotated by ``rotation (3, 3)`` about its vertex centroid (faces unchanged)."""
    c = mesh.vertices.mean(0)
    v = (mesh.vertices - c) @ np.asarray(rotation, np.float64).T + c
    return mesh.replace(vertices=v.astype(mesh.vertices.dtype))


def _check_model(model) -> None:
    bc = model.backbone_config()
    if model.backbone != "diffusionnet" or "xyz" not in getattr(bc, "input", ""):
        raise DfmError(f"rotation search needs a DiffusionNet model with xyz in its input; this one is "
                       f"{model.backbone} with input {getattr(bc, 'input', '?')!r}, which a rotation does not "
                       "change (nothing to align)")


@functools.lru_cache(maxsize=8)
def _features(model):
    """The jitted ``(params, rec) -> (F1, F2)`` of the model."""
    return jax.jit(lambda params, rec: shape_features(params, model, rec))


@functools.lru_cache(maxsize=8)
def _scorer(model, loss_cfg):
    """The jitted ``(params, rec, ref_rec, ref_feats, rotations (C, 3, 3), key) -> (C,)``
    unsupervised losses of (rec rotated by each candidate, reference)."""
    ucfg = UnsupervisedConfig.from_items(loss_cfg)

    def score(params, rec, ref_rec, ref_feats, rotations, key):
        def one(rot):
            r = {**rec, "xyz": rec["xyz"] @ rot.T}
            _, terms = pair_terms(shape_features(params, model, r), ref_feats, r, ref_rec, model.k, model.lam,
                                  ucfg, key)
            return weighted_total(terms, ucfg)

        return jax.lax.map(one, rotations)

    return jax.jit(score)


def search_rotation(model, params, rec: Dict[str, Any], ref_rec: Dict[str, Any], cfg: AlignConfig = AlignConfig(),
                    ref_feats=None) -> Alignment:
    """The rotation of one shape record into the reference record's frame (module docstring).

    Args:
      model: the network's config (DiffusionNet, ``xyz`` in its input).
      params: its parameters.
      rec / ref_rec: shape records of the same padded size with ``fm_orient``
        (:func:`dfmjax.batching.bank_from_meshes` with ``orient_fn=orientation_tensor``).
      cfg: the search's rounds and loss options.
      ref_feats: the reference's ``(F1, F2)`` features (computed when not given).

    Non-finite losses: in the global round (the identity among the candidates) any
    non-finite loss raises :class:`DfmError`, since it means the shape's record or the model
    is broken, not one rotation; in the local rounds a candidate with a non-finite loss
    is skipped (it can never replace the best rotation so far), and a round whose every
    candidate is non-finite keeps that rotation.
    """

    _check_model(model)
    if ref_feats is None:
        ref_feats = _features(model)(params, ref_rec)
    score = _scorer(model, cfg.loss_cfg)
    key = jax.random.PRNGKey(cfg.seed)
    real = lambda r: np.asarray(r["xyz"])[np.asarray(r["mask"]) > 0]  # noqa: E731
    cands = global_candidates(real(rec), real(ref_rec))
    losses = np.asarray(score(params, rec, ref_rec, ref_feats, jnp.asarray(cands, jnp.float32), key))
    if not np.all(np.isfinite(losses)):
        raise DfmError("rotation search: the unsupervised loss is not finite for some candidate rotation")
    loss_identity = float(losses[-1])
    best = int(np.argmin(losses))
    rot, loss = cands[best], float(losses[best])
    history = [loss]
    rng = np.random.default_rng(cfg.seed)
    for radius in cfg.rounds_deg:
        cands = local_candidates(rot, radius, rng)
        losses = np.asarray(score(params, rec, ref_rec, ref_feats, jnp.asarray(cands, jnp.float32), key))
        best = int(np.argmin(np.where(np.isfinite(losses), losses, np.inf)))
        if losses[best] < loss:
            rot, loss = cands[best], float(losses[best])
        history.append(loss)
    return Alignment(rotation=rot, loss=loss, loss_identity=loss_identity, losses=tuple(history))


def align_meshes(model, params, meshes: Sequence[Mesh], reference: Mesh, cfg: AlignConfig = AlignConfig(),
                 progress: bool = False, use_cache: bool = True) -> List[Alignment]:
    """:func:`search_rotation` for every mesh against ``reference`` (a shape posed like the
    training set). Returns one :class:`Alignment` per mesh, in order; rotate with
    :func:`rotate_mesh`."""
    from tqdm import tqdm

    _check_model(model)
    if not meshes:
        return []
    bank = bank_from_meshes([reference, *meshes], model, orient_fn=orientation_tensor, progress=progress,
                            use_cache=use_cache)
    recs = {k: jnp.asarray(v) for k, v in bank.records.items()}
    one = lambda i: {k: v[i] for k, v in recs.items()}  # noqa: E731
    ref = one(0)
    ref_feats = _features(model)(params, ref)
    out = []
    for i in tqdm(range(1, len(meshes) + 1), desc="rotation search", disable=not progress, file=sys.stderr):
        out.append(search_rotation(model, params, one(i), ref, cfg, ref_feats=ref_feats))
    return out


class RotatedDataset:
    """A read-only view of a :class:`dfmjax.datasets.ShapeDataset` whose ``mesh(name)`` is
    rotated by ``rotations[name]`` (:func:`rotate_mesh`) for the shapes named there;
    everything else (splits, ground truth, bases: a rotation changes none of them) is the
    dataset's own."""

    def __init__(self, dataset, rotations: Dict[str, np.ndarray]):
        self._dataset = dataset
        self._rotations = {n: np.asarray(r, np.float64) for n, r in rotations.items()}

    def mesh(self, name: str) -> Mesh:
        m = self._dataset.mesh(name)
        r = self._rotations.get(name)
        return m if r is None else rotate_mesh(m, r)

    def __getattr__(self, attr):
        return getattr(self._dataset, attr)

    def __repr__(self):
        return f"RotatedDataset({self._dataset!r}, {len(self._rotations)} rotated)"
