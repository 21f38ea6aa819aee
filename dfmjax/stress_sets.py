"""Stress sets: the test shapes of a dataset as a user might bring them (rotated, scaled, re-wound, resampled).

:func:`write_stress_set` writes one set, in the dataset layout every tool reads::

    <out>/<prefix>_<stress>/
      stress.json                # parameters, the transform of every shape, rejections, files
      train.txt                  # empty (a stress set is for evaluation only)
      test.txt                   # the stressed copies only
      pairs.txt                  # canonical source -> stressed target (see Pairs)
      <meshdir>/                 # the source's mesh folder name (FAUST_r: vtx_5k)
        <name>.off               # byte copy of each source test shape (canonical form)
        <name>__<tag>.off        # its stressed copy
        corres/<stem>.vts, <stem>.sym.vts  (+ .mask, .sym.mask for resampled copies)

Stresses (``<tag>`` in brackets; every random draw comes from
``SeedSequence([seed, crc32(name), crc32(stress)])``, so a shape's copy does not
depend on which other shapes are written):

* ``so3`` [``so3``]: a uniformly random rotation (Haar measure on SO(3),
  ``scipy.spatial.transform.Rotation.random``) about the shape's vertex centroid.
* ``rigid_scale`` [``rigid_scale``]: a uniform scale ``s`` (log-uniform in
  ``scale_range``, default [0.1, 10]) about the vertex centroid, then a translation
  uniform in the ball of radius ``max_translation`` (default 10) times the scaled
  shape's bounding-box diagonal.
* ``flipped`` [``flipped``]: every face reversed (``faces[:, ::-1]``), geometry
  unchanged. :func:`dfmjax.mesh.load_mesh` re-orients these on loading (and
  warns for each), which is what this set checks.
* ``resampled`` [``sampling_<level>``]: :func:`dfmjax.perturb.perturb` kind
  ``"sampling"`` at each of ``levels`` (new vertices and connectivity), with the
  seed of :func:`dfmjax.perturb_dataset.perturbation_seed` (the same copies
  ``write_perturbed_dataset`` makes). Its carried landmarks are written as
  perturb gives them; dropped lines (none for this kind so far) hold the
  placeholder with a 0 in the ``.mask`` files (:mod:`dfmjax.perturb_dataset`).

The first three keep vertex order, so the ground truth is the source's.

Pairs
    ``pairs.txt`` pairs each canonical source shape ``a`` with the stressed copy
    of every OTHER test shape ``b`` (the source stays as it was trained, the
    target is what a user brings): the same 380 ordered pairs as FAUST_r's test
    protocol, for the rigid stresses. For ``resampled``, ``pair_levels="cycle"``
    (default) gives ordered pair ``i`` (in the test protocol's order) the level
    ``levels[i % len(levels)]``, so every level gets the same share of the 380
    pairs; ``"all"`` pairs every source with every level of every other shape
    (380 x levels pairs). ``--pairs test`` of ``experiments/evaluate.py`` gives
    instead all ordered pairs of the stressed copies (both sides stressed).
    Self-symmetry is scored by evaluate.py on every shape named in the pairs; with
    ``pairs.txt`` that includes the canonical sources, so read the stressed
    copies' self-symmetry from the ``per_shape`` rows whose name holds ``__``.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import sys
import zlib
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from dfmjax import perturb as P
from dfmjax.cache import atomic_write_text, load_json
from dfmjax.datasets import ShapeDataset, mask_text, vts_text
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, save_off
from dfmjax.parallel import map_with_progress
from dfmjax.perturb_dataset import PLACEHOLDER, perturbation_seed, perturbed_name

__all__ = ["STRESSES", "stress_rng", "rotate", "rigid_scale", "flip", "write_stress_set",
           "inverse_rotations"]

STRESSES = ("so3", "rigid_scale", "flipped", "resampled")
MANIFEST = "stress.json"
_VERSION = 1


def stress_rng(seed: int, name: str, stress: str) -> np.random.Generator:
    """The generator of one shape's stress: ``SeedSequence([seed, crc32(name), crc32(stress)])``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(name.encode()),
                                                         zlib.crc32(stress.encode())]))


def rotate(mesh: Mesh, rng: np.random.Generator) -> Tuple[Mesh, dict]:
    """A uniformly random rotation ``R`` (3, 3) about the vertex centroid ``c``: ``v' = (v - c) R^T + c``."""
    from scipy.spatial.transform import Rotation

    R = Rotation.random(random_state=rng).as_matrix()
    c = mesh.vertices.mean(0)
    return mesh.replace(vertices=(mesh.vertices - c) @ R.T + c), {"rotation": R.tolist(), "centre": c.tolist()}


def rigid_scale(mesh: Mesh, rng: np.random.Generator, scale_range=(0.1, 10.0),
                max_translation: float = 10.0) -> Tuple[Mesh, dict]:
    """``v' = s (v - c) + c + t``: ``s`` log-uniform in ``scale_range``, ``t`` uniform in the ball of radius
    ``max_translation`` x the scaled bounding-box diagonal."""
    lo, hi = float(scale_range[0]), float(scale_range[1])
    if not 0 < lo <= hi:
        raise DfmError(f"scale range {scale_range} must satisfy 0 < low <= high")
    s = float(np.exp(rng.uniform(np.log(lo), np.log(hi))))
    c = mesh.vertices.mean(0)
    v = s * (mesh.vertices - c) + c
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    t = d * max_translation * diag * rng.uniform() ** (1.0 / 3.0)
    return mesh.replace(vertices=v + t), {"scale": s, "translation": t.tolist(), "centre": c.tolist()}


def flip(mesh: Mesh) -> Tuple[Mesh, dict]:
    """Every face reversed (``faces[:, ::-1]``)."""
    return mesh.replace(faces=mesh.faces[:, ::-1]), {"faces_reversed": True}


def _resample_job(job):
    """(mesh, vts, sym, level, seed, name, use_cache) -> Perturbed or the rejection message (module level: picklable)."""
    mesh, vts, sym, level, seed, name, use_cache = job
    try:
        return P.perturb_cached(mesh, {"vts": vts, "sym": sym}, "sampling", level,
                                perturbation_seed(seed, name, "sampling"), use_cache=use_cache)
    except DfmError as e:
        return str(e)


def write_stress_set(src_root: str, out_root: str, stress: str, split: str = "test", seed: int = 0,
                     prefix: Optional[str] = None, levels: Sequence[int] = (1, 2, 3, 4, 5),
                     scale_range=(0.1, 10.0), max_translation: float = 10.0, pair_levels: str = "cycle",
                     workers: int = 1, use_cache: bool = True, progress: bool = True) -> str:
    """Write the stress set ``<out_root>/<prefix>_<stress>/`` from the ``split`` shapes of ``src_root``.

    Layout, stresses and pairs: the module docstring. Every file is written atomically and
    ``stress.json`` last; rerunning with the same parameters on a complete set returns at once;
    a non-empty folder without ``stress.json`` is refused (user data is never overwritten); a set
    written with other parameters is replaced.

    Args:
      src_root: dataset root in the ``off + corres/*.vts`` layout (read only).
      out_root: parent folder of the set.
      stress: one of :data:`STRESSES`.
      split: the source split whose shapes are stressed (``test``).
      seed: the seed of every draw (:func:`stress_rng`; resampling: ``perturbation_seed``).
      prefix: set-name prefix (default: the source root's folder name, lower-cased, up to ``_``:
        ``FAUST_r`` -> ``faust``).
      levels: resampling levels (1..5).
      scale_range, max_translation: the ``rigid_scale`` draw (:func:`rigid_scale`).
      pair_levels: ``"cycle"`` or ``"all"`` (resampled pairs; module docstring).
      workers: processes for resampling (:func:`dfmjax.parallel.map_with_progress`).

    Returns:
      The set's absolute folder.
    """
    from tqdm import tqdm

    if stress not in STRESSES:
        raise DfmError(f"unknown stress {stress!r}; choose from {', '.join(STRESSES)}")
    if pair_levels not in ("cycle", "all"):
        raise DfmError(f"pair_levels must be 'cycle' or 'all', got {pair_levels!r}")
    src = ShapeDataset(src_root)
    names = src.split(split)
    if len(names) < 2:
        raise DfmError(f"{src.root}: split {split!r} has {len(names)} shapes; a stress set needs at least 2")
    levels = sorted({int(lv) for lv in levels}) if stress == "resampled" else []
    if stress == "resampled" and (not levels or min(levels) < 1 or max(levels) > 5):
        raise DfmError(f"resampling levels must be in 1..5, got {levels}")
    prefix = prefix or os.path.basename(src.root.rstrip(os.sep)).split("_")[0].lower()
    set_dir = os.path.join(os.path.abspath(out_root), f"{prefix}_{stress}")
    if os.path.commonpath([set_dir, src.root]) in (set_dir, src.root):
        raise DfmError(f"{set_dir}: output must not be inside the source {src.root} (or contain it)")
    params = json.loads(json.dumps(dict(
        writer="dfmjax.stress_sets", version=_VERSION, src_root=src.root, split=split, names=names, stress=stress,
        seed=int(seed), levels=levels, pair_levels=pair_levels if levels else None,
        scale_range=[float(x) for x in scale_range] if stress == "rigid_scale" else None,
        max_translation=float(max_translation) if stress == "rigid_scale" else None)))
    old = load_json(os.path.join(set_dir, MANIFEST))
    if old is not None:
        if old.get("params") == params and old.get("complete") and all(
                os.path.isfile(os.path.join(set_dir, p)) for p in old.get("files", [])):
            return set_dir
        for p in old.get("files", []):
            if os.path.isfile(os.path.join(set_dir, p)):
                os.unlink(os.path.join(set_dir, p))
    elif os.path.isdir(set_dir) and os.listdir(set_dir):
        raise DfmError(f"{set_dir}: not empty and holds no {MANIFEST}; refusing to write a stress set there")
    meshdir_rel = os.path.relpath(src.mesh_dir, src.root)
    meshdir = os.path.normpath(os.path.join(set_dir, meshdir_rel))
    corres = os.path.join(meshdir, "corres")
    os.makedirs(corres, exist_ok=True)
    atomic_write_text(os.path.join(set_dir, MANIFEST), json.dumps(dict(params=params, complete=False), indent=1))
    files: List[str] = []
    shapes: List[dict] = []
    rejected: List[dict] = []

    def rel(p):
        files.append(os.path.relpath(p, set_dir))

    def write_gt(stem, vts, sym, kept_vts=None, kept_sym=None):
        for suffix, idx in ((".vts", vts), (".sym.vts", sym)):
            atomic_write_text(os.path.join(corres, stem + suffix), vts_text(idx))
            rel(os.path.join(corres, stem + suffix))
        if kept_vts is not None:
            for suffix, m in ((".mask", kept_vts), (".sym.mask", kept_sym)):
                atomic_write_text(os.path.join(corres, stem + suffix), mask_text(m))
                rel(os.path.join(corres, stem + suffix))

    # the canonical sources: byte copies (so content-keyed caches of the source dataset apply)
    for n in tqdm(names, desc=f"{prefix}_{stress}: sources", disable=not progress, file=sys.stderr):
        path = src.mesh_path(n)
        dst = os.path.join(meshdir, os.path.basename(path))
        tmp = dst + ".tmp-copy"
        shutil.copyfile(path, tmp)
        os.replace(tmp, dst)
        rel(dst)
        write_gt(n, src.landmarks(n), src.sym_landmarks(n))

    stressed: Dict[str, List[Tuple[Optional[int], str]]] = {n: [] for n in names}
    if stress == "resampled":
        jobs = [(src.mesh(n), src.landmarks(n), src.sym_landmarks(n), lv, int(seed), n, use_cache)
                for n in names for lv in levels]
        results = map_with_progress(_resample_job, jobs, desc=f"{prefix}_{stress}: resampling", progress=progress,
                                    workers=workers)
        for job, r in zip(jobs, results):
            n, lv = job[5], job[3]
            if isinstance(r, str):
                rejected.append(dict(base=n, level=lv, reason=r))
                continue
            stem = perturbed_name(n, "sampling", lv)
            save_off(os.path.join(meshdir, stem + ".off"), r.mesh.replace(name=stem))
            rel(os.path.join(meshdir, stem + ".off"))
            write_gt(stem, r.full_landmarks("vts", PLACEHOLDER - 1), r.full_landmarks("sym", PLACEHOLDER - 1),
                     r.kept["vts"], r.kept["sym"])
            stressed[n].append((lv, stem))
            shapes.append(dict(name=stem, base=n, level=lv, n_vertices=r.mesh.n_vertices,
                               kept_vts=int(r.kept["vts"].sum()), kept_sym=int(r.kept["sym"].sum()),
                               distortion=r.distortion))
    else:
        for n in tqdm(names, desc=f"{prefix}_{stress}: stressed copies", disable=not progress, file=sys.stderr):
            mesh = src.mesh(n)
            rng = stress_rng(seed, n, stress)
            if stress == "so3":
                new, info = rotate(mesh, rng)
            elif stress == "rigid_scale":
                new, info = rigid_scale(mesh, rng, scale_range, max_translation)
            else:
                new, info = flip(mesh)
            stem = f"{n}__{stress}"
            save_off(os.path.join(meshdir, stem + ".off"), new.replace(name=stem))
            rel(os.path.join(meshdir, stem + ".off"))
            write_gt(stem, src.landmarks(n), src.sym_landmarks(n))
            stressed[n].append((None, stem))
            shapes.append(dict(name=stem, base=n, n_vertices=new.n_vertices, **info))

    pairs, k = [], 0
    for a, b in itertools.permutations(names, 2):
        copies = dict(stressed[b])
        if stress == "resampled" and pair_levels == "cycle":
            lv = levels[k % len(levels)]
            k += 1
            if lv in copies:
                pairs.append((a, copies[lv]))
        else:
            pairs.extend((a, stem) for _, stem in stressed[b])
    if not pairs:
        raise DfmError(f"{set_dir}: no stressed copy could be made ({len(rejected)} rejected)")
    test = [s["name"] for s in shapes]
    for fname, text in (("train.txt", ""), ("test.txt", "".join(t + "\n" for t in test)),
                        ("pairs.txt", "".join(f"{a} {b}\n" for a, b in pairs))):
        atomic_write_text(os.path.join(set_dir, fname), text)
        rel(os.path.join(set_dir, fname))
    meta = dict(params=params, complete=True, n_sources=len(names), n_stressed=len(test), n_pairs=len(pairs),
                shapes=shapes, rejected=rejected, files=files)
    atomic_write_text(os.path.join(set_dir, MANIFEST), json.dumps(meta, indent=1))
    return set_dir


def inverse_rotations(set_root: str) -> Dict[str, np.ndarray]:
    """``{shape name: (3, 3) R^T}``, the inverse of every rotation a stress set's ``stress.json``
    records (:func:`rotate`); ``{}`` when the folder has no ``stress.json``. Shapes without a
    rotation are left out (the caller's default is the identity).

    Raises:
      DfmError: the manifest exists but cannot be read, or a rotation is not 3 x 3.
    """
    path = os.path.join(set_root, MANIFEST)
    manifest = load_json(path)
    if manifest is None:
        return {}
    try:
        out = {d["name"]: np.asarray(d["rotation"], np.float64).T for d in manifest["shapes"] if "rotation" in d}
    except (KeyError, TypeError, ValueError) as e:
        raise DfmError(f"{path}: not a stress-set manifest ({type(e).__name__}: {e})") from None
    bad = [n for n, r in out.items() if r.shape != (3, 3)]
    if bad:
        raise DfmError(f"{path}: the rotation of {bad[0]} is not 3 x 3")
    return out

