"""Perturbed copies of a dataset, in the same ``off + corres/*.vts`` layout, and masked scoring.

:func:`write_perturbed_dataset` applies the perturbations of :mod:`dfmjax.perturb`
to shapes of any dataset root (FAUST_r, TOSCA, the synthetic family, a user's
own) and writes the results beside (optionally) clean copies::

    <out_root>/
      perturbations.json            # parameters, every written shape, rejections
      train.txt, test.txt           # the split (see below)
      <meshdir>/                    # the source's mesh folder name (e.g. vtx_5k)
        <name>.off                  # clean copy (include_clean=True)
        <name>__<kind>_<level>.off  # e.g. horse0__holes_3.off
        corres/<stem>.vts           # 1-based, one line per template landmark (L lines)
        corres/<stem>.sym.vts
        corres/<stem>.mask          # L lines of 0/1: is line i of <stem>.vts valid?
        corres/<stem>.sym.mask      # L lines of 0/1: is line i of <stem>.sym.vts valid?

Dropped landmarks (the convention)
    A perturbation that removes vertices (holes, micro-holes, a topological
    shortcut) drops the landmarks that fell on them; they are never guessed.
    The ``.vts`` format has no "missing" value and the project's reader
    (:func:`dfmjax.datasets.read_vts`) needs every line to be a vertex, and
    line ``i`` of every shape must stay template point ``i``. So every
    ``.vts``/``.sym.vts`` keeps all L lines, a dropped line holds the
    placeholder ``1`` (:data:`PLACEHOLDER`, the first vertex: a syntactically
    valid index that MEANS NOTHING), and ``corres/<stem>.mask`` /
    ``.sym.mask`` say which lines are real (1) and which are placeholders
    (0). A shape with no mask file has every line real. Scoring must use only
    rows real on both sides: :func:`masked_ground_truth`. A tool that ignores
    the masks reads the placeholders as landmarks and scores wrongly, so score
    perturbed datasets with this module (or a reader that honours masks).

Split
    A shape goes to ``train.txt`` iff its base shape is in ``train_names``
    and it is clean or its level is in ``train_levels``; everything else
    goes to ``test.txt`` (the paper's Section 3.6 split: clean training
    shapes plus their levels 1-3).

Seeds
    The perturbation of base shape ``name`` by ``kind`` uses
    ``SeedSequence([seed, crc32(name), crc32(kind)])`` at every level, so the
    levels of one (shape, kind) are nested (same noise field, same hole
    centres; see :mod:`dfmjax.perturb`) and the output is a deterministic
    function of the inputs.
"""

from __future__ import annotations

import json
import os
import sys
import zlib
from typing import List, Optional, Sequence, Tuple

import numpy as np

from dfmjax import perturb as P
from dfmjax.cache import atomic_write_text, load_json
from dfmjax.datasets import GroundTruth, ShapeDataset, mask_text, read_mask, vts_text
from dfmjax.errors import DfmError
from dfmjax.mesh import save_off
from dfmjax.metrics import landmark_errors

__all__ = [
    "MANIFEST",
    "PLACEHOLDER",
    "SEPARATOR",
    "perturbed_name",
    "parse_name",
    "perturbation_seed",
    "write_perturbed_dataset",
    "read_manifest",
    "read_mask",
    "landmark_masks",
    "masked_ground_truth",
    "masked_landmark_errors",
]

MANIFEST = "perturbations.json"
PLACEHOLDER = 1  # the 1-based value written on a dropped line of a .vts file (meaningless; see the masks)
SEPARATOR = "__"
_WRITER_VERSION = 1


def perturbed_name(name: str, kind: str, level: int) -> str:
    """``"<name>__<kind>_<level>"``, the stem of a perturbed copy."""
    return f"{name}{SEPARATOR}{kind}_{int(level)}"


def parse_name(stem: str) -> Tuple[str, Optional[str], Optional[int]]:
    """Inverse of :func:`perturbed_name`: ``(base, kind, level)``; ``(stem, None, None)`` for a clean shape."""
    if SEPARATOR not in stem:
        return stem, None, None
    base, rest = stem.rsplit(SEPARATOR, 1)
    kind, _, level = rest.rpartition("_")
    if not kind or not level.isdigit():
        return stem, None, None
    return base, kind, int(level)


def perturbation_seed(seed: int, name: str, kind: str) -> np.random.SeedSequence:
    """The seed of every level of ``kind`` on base shape ``name`` (stable across runs and machines)."""
    return np.random.SeedSequence([int(seed), zlib.crc32(name.encode()), zlib.crc32(kind.encode())])


def _stem_files(meshdir: str, stem: str) -> List[str]:
    c = os.path.join(meshdir, "corres")
    return [os.path.join(meshdir, stem + ".off")] + [
        os.path.join(c, stem + s) for s in (".vts", ".sym.vts", ".mask", ".sym.mask")
    ]


def read_manifest(root: str) -> Optional[dict]:
    """The ``perturbations.json`` of a dataset root written by :func:`write_perturbed_dataset`, or None."""
    return load_json(os.path.join(os.path.abspath(root), MANIFEST))


def write_perturbed_dataset(
    src_root: str,
    out_root: str,
    names: Optional[Sequence[str]] = None,
    kinds: Optional[Sequence[str]] = None,
    levels: Sequence[int] = (1, 2, 3, 4, 5),
    seed: int = 0,
    include_clean: bool = True,
    train_names: Optional[Sequence[str]] = None,
    train_levels: Sequence[int] = (1, 2, 3),
    use_cache: bool = True,
    progress: bool = True,
) -> str:
    """Write perturbed copies of ``names`` of the dataset at ``src_root`` into ``out_root``.

    For every base shape and every ``(kind, level)`` the perturbed mesh
    ``<name>__<kind>_<level>.off`` and its ``.vts``, ``.sym.vts``, ``.mask``,
    ``.sym.mask`` are written (layout and the dropped-landmark convention: the
    module docstring), plus clean copies when ``include_clean``, the split files
    and ``perturbations.json`` (written last; it lists every shape with its
    kind, level, kept landmark counts and measured distortion, and every
    rejected ``(shape, kind, level)`` with the reason). Every file is written
    atomically. A perturbation that cannot produce a valid mesh
    (:class:`DfmError` from :func:`dfmjax.perturb.perturb`) is skipped and
    recorded, not fatal.

    When ``out_root`` already holds a complete dataset written with the same
    parameters it is reused as is (the call is then instant). A non-empty
    ``out_root`` with no ``perturbations.json`` is refused, so user data is
    never overwritten.

    Args:
      src_root: a dataset root in the ``off + corres/*.vts`` layout (read-only).
      out_root: where to write.
      names: base shapes (default: all shapes of ``src_root``).
      kinds: perturbation kinds (default: all of :data:`dfmjax.perturb.KINDS`).
      levels: strengths, each in 1..5.
      seed: the seed of every perturbation (:func:`perturbation_seed`).
      include_clean: also write unperturbed copies of the base shapes.
      train_names: base shapes whose clean copy and levels ``train_levels`` go
        to ``train.txt`` (default: the source's own training split, or none).
      train_levels: perturbation levels of ``train_names`` used for training.
      use_cache: cache perturbations on disk (:func:`dfmjax.perturb.perturb_cached`).

    Returns:
      The absolute ``out_root``.
    """
    from tqdm import tqdm

    src = ShapeDataset(src_root)
    out_root = os.path.abspath(out_root)
    if os.path.commonpath([out_root, src.root]) in (out_root, src.root):
        raise DfmError(f"{out_root}: output must not be inside the source {src.root} (or contain it)")
    names = list(src.names if names is None else names)
    kinds = list(P.KINDS if kinds is None else kinds)
    levels = sorted({int(lv) for lv in levels})
    for n in names:
        src.mesh_path(n)
    for k in kinds:
        if k not in P.KINDS:
            raise DfmError(f"unknown perturbation {k!r}; choose from {', '.join(P.KINDS)}")
    for lv in levels:
        if lv not in P.LEVELS:
            raise DfmError(f"perturbation level {lv} out of range 1..5")
    if not names:
        raise DfmError(f"{src.root}: no shapes to perturb")
    if train_names is None:
        try:
            train_names = [n for n in src.split("train") if n in set(names)]
        except DfmError:
            train_names = []
    train_names = list(train_names)
    unknown = sorted(set(train_names) - set(names))
    if unknown:
        raise DfmError(f"train_names not among the shapes to perturb: {', '.join(unknown[:5])}")
    train_levels = sorted({int(lv) for lv in train_levels})
    meshdir_rel = os.path.relpath(src.mesh_dir, src.root)
    params = dict(writer="dfmjax.perturb_dataset", version=_WRITER_VERSION, perturb_version=P._CACHE_VERSION,
                  src_root=src.root, meshdir=meshdir_rel, names=names, kinds=kinds, levels=levels, seed=int(seed),
                  include_clean=bool(include_clean), train_names=train_names, train_levels=train_levels)
    params = json.loads(json.dumps(params))
    old = read_manifest(out_root)
    if old is not None:
        if old.get("params") == params and old.get("complete") and all(
            os.path.isfile(os.path.join(out_root, p)) for s in old.get("shapes", []) for p in s["files"]
        ):
            return out_root
    elif os.path.isdir(out_root) and os.listdir(out_root):
        raise DfmError(f"{out_root}: not empty and holds no {MANIFEST}; refusing to write a perturbed dataset there")
    meshdir = os.path.join(out_root, meshdir_rel)
    # claim the folder first; files of an older manifest are removed at the end if no longer written
    atomic_write_text(os.path.join(out_root, MANIFEST),
                      json.dumps(dict(params=params, complete=False, shapes=(old or {}).get("shapes", [])), indent=1))
    shapes, rejected = [], []
    train_set = set(train_names)

    def write(stem, mesh, vts, sym, kept_vts, kept_sym, record):
        save_off(os.path.join(meshdir, stem + ".off"), mesh.replace(name=stem))
        c = os.path.join(meshdir, "corres")
        atomic_write_text(os.path.join(c, stem + ".vts"), vts_text(vts))
        atomic_write_text(os.path.join(c, stem + ".sym.vts"), vts_text(sym))
        atomic_write_text(os.path.join(c, stem + ".mask"), mask_text(kept_vts))
        atomic_write_text(os.path.join(c, stem + ".sym.mask"), mask_text(kept_sym))
        record["files"] = [os.path.relpath(p, out_root) for p in _stem_files(meshdir, stem)]
        shapes.append(record)

    jobs = [(n, None, None) for n in names] if include_clean else []
    jobs += [(n, k, lv) for n in names for k in kinds for lv in levels]
    for base, kind, level in tqdm(jobs, desc="perturbed shapes", disable=not progress, file=sys.stderr):
        mesh = src.mesh(base)
        vts, sym = src.landmarks(base), src.sym_landmarks(base)
        split = "train" if base in train_set and (kind is None or level in train_levels) else "test"
        if kind is None:
            ones = np.ones(len(vts), bool)
            write(base, mesh, vts, sym, ones, np.ones(len(sym), bool),
                  dict(name=base, base=base, kind=None, level=None, split=split, n_vertices=mesh.n_vertices,
                       kept_vts=len(vts), kept_sym=len(sym), n_landmarks=len(vts), distortion=0.0))
            continue
        try:
            r = P.perturb_cached(mesh, {"vts": vts, "sym": sym}, kind, level, perturbation_seed(seed, base, kind),
                                 use_cache=use_cache)
        except DfmError as e:
            rejected.append(dict(base=base, kind=kind, level=level, reason=str(e)))
            continue
        stem = perturbed_name(base, kind, level)
        write(stem, r.mesh, r.full_landmarks("vts", PLACEHOLDER - 1), r.full_landmarks("sym", PLACEHOLDER - 1),
              r.kept["vts"], r.kept["sym"],
              dict(name=stem, base=base, kind=kind, level=level, split=split, n_vertices=r.mesh.n_vertices,
                   kept_vts=int(r.kept["vts"].sum()), kept_sym=int(r.kept["sym"].sum()), n_landmarks=len(vts),
                   distortion=r.distortion))
    written = {p for s in shapes for p in s["files"]}
    for s in (old or {}).get("shapes", []):
        for p in s.get("files", []):
            if p not in written and os.path.isfile(os.path.join(out_root, p)):
                os.unlink(os.path.join(out_root, p))
    train = [s["name"] for s in shapes if s["split"] == "train"]
    test = [s["name"] for s in shapes if s["split"] == "test"]
    atomic_write_text(os.path.join(out_root, "train.txt"), "".join(n + "\n" for n in train))
    atomic_write_text(os.path.join(out_root, "test.txt"), "".join(n + "\n" for n in test))
    meta = dict(params=params, complete=True, shapes=shapes, rejected=rejected, n_train=len(train), n_test=len(test),
                dropped_landmark_placeholder=PLACEHOLDER,
                convention="dropped .vts/.sym.vts lines hold the placeholder; corres/<stem>.mask / .sym.mask "
                           "(0/1 per line) say which lines are real")
    atomic_write_text(os.path.join(out_root, MANIFEST), json.dumps(meta, indent=1))
    return out_root


# ----------------------------------------------------------------------------------- masked scoring


def landmark_masks(dataset: ShapeDataset, name: str) -> Tuple[np.ndarray, np.ndarray]:
    """``(mask_vts, mask_sym)``, ``(L,) bool`` each: which lines of the shape's ``.vts`` /
    ``.sym.vts`` are real landmarks (all True where no mask file exists)."""
    return dataset.landmark_mask(name), dataset.landmark_mask(name, sym=True)


def masked_ground_truth(dataset: ShapeDataset, src: str, tgt: str, kind: str,
                        rows: Optional[np.ndarray] = None) -> GroundTruth:
    """:meth:`ShapeDataset.ground_truth` restricted to the rows real on both sides.

    ``kind``: ``"direct"`` (``src.vts`` rows with ``tgt.vts``, kept where both
    masks are 1), ``"symmetric"`` (``src.vts`` with ``tgt.sym.vts``) or
    ``"self_symmetry"`` (``src.vts`` with ``src.sym.vts``). ``rows``: optional
    ``(L,) bool``, score only these template rows (e.g. a fixed random subset).
    Returns ``GroundTruth(src (K,), tgt (K,), kind)``, 0-based, ``K <= L``.
    """
    return dataset.ground_truth(src, tgt, kind, rows)


def masked_landmark_errors(p2p_ab: np.ndarray, dataset: ShapeDataset, src: str, tgt: str, kind: str,
                           geo_b, rows: Optional[np.ndarray] = None) -> np.ndarray:
    """Per-landmark normalised geodesic errors ``(K,) float64`` (NOT x100) of the point map
    ``p2p_ab`` (``(n_src,)`` indices into ``tgt``) on the rows real on both shapes (and in
    ``rows`` when given); ``geo_b``: a :class:`dfmjax.geodesic.GeodesicDistances` of the target."""
    return landmark_errors(p2p_ab, masked_ground_truth(dataset, src, tgt, kind, rows), geo_b)
