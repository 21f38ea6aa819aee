"""Shape collections in the published ``off + corres/*.vts + corres/*.sym.vts`` layout.

A *dataset root* is either the folder that holds the ``.off`` meshes and a
``corres/`` folder, or a folder with exactly one such sub-folder (FAUST_r and
TOSCA_animals keep theirs in ``vtx_5k/``)::

    FAUST_r/
      test_pairs.txt            # optional: pairs for axiomatic methods
      train.txt, test.txt       # optional: explicit split (one name a line)
      vtx_5k/
        tr_reg_000.off
        corres/tr_reg_000.vts       # 1-based vertex of each template landmark
        corres/tr_reg_000.sym.vts   # 1-based vertex of the mirrored landmark

Line ``i`` of every shape's ``.vts`` is the same template point, so the
direct ground truth pairs ``A.vts[i]`` with ``B.vts[i]``, the symmetric one
``A.vts[i]`` with ``B.sym.vts[i]`` and the self-symmetry of A ``A.vts[i]``
with ``A.sym.vts[i]``. Landmarks are returned 0-based.

Splits: ``train.txt``/``test.txt`` when present; otherwise FAUST_r's protocol
(``tr_reg_000``-``079`` train, ``080``-``099`` test) when the names match it; otherwise
the training split is every shape not listed in ``test.txt`` (with no split file at all:
every shape, so that a folder of meshes and nothing else trains as it is).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import os
import re
from typing import List, Optional, Tuple

import numpy as np

from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, load_mesh, total_area
from dfmjax.spectral import Basis, fmap_from_landmarks, laplacian_basis

__all__ = ["ShapeDataset", "link_shape", "GroundTruth", "read_index_file", "read_vts", "read_mask", "vts_text", "mask_text", "read_pairs", "landmark_subset", "shape_class", "MESH_EXTENSIONS"]

MESH_EXTENSIONS = (".off", ".ply", ".obj")


def read_index_file(path: str, first: int, n_vertices: Optional[int] = None, expected_len: Optional[int] = None,
                    kind: str = "ground-truth", unit: str = "landmarks", expected_why: str = "") -> np.ndarray:
    """Read a file of vertex indices, one a line, numbered from ``first`` (1 for ``.vts``, 0 for
    point maps), as ``(L,) int64`` 0-based.

    Raises :class:`DfmError` naming the file when it is missing, unreadable, of the wrong
    length (``expected_len``) or indexes a vertex that does not exist (``n_vertices``);
    ``kind`` and ``unit`` name the file's content in the messages, ``expected_why`` says where
    ``expected_len`` comes from.
    """
    if not os.path.isfile(path):
        raise DfmError(f"{path}: {kind} file is missing")
    try:
        vals = np.loadtxt(path, dtype=np.float64, ndmin=1)
    except Exception as e:
        raise DfmError(f"{path}: cannot parse {kind} file ({e})") from None
    if vals.ndim != 1 or len(vals) == 0:
        raise DfmError(f"{path}: a {kind} file must be one integer per line")
    if not np.all(vals == np.round(vals)):
        raise DfmError(f"{path}: {kind} file holds non-integer values")
    idx = vals.astype(np.int64) - int(first)
    if expected_len is not None and len(idx) != expected_len:
        raise DfmError(f"{path}: has {len(idx)} {unit}, expected {expected_len}{expected_why}")
    if idx.min() < 0 or (n_vertices is not None and idx.max() >= n_vertices):
        last = "" if n_vertices is None else n_vertices - 1 + int(first)
        raise DfmError(f"{path}: vertex index out of range {first}..{last} "
                       f"(found {idx.min() + int(first)}..{idx.max() + int(first)})")
    return idx


def read_vts(path: str, n_vertices: Optional[int] = None, expected_len: Optional[int] = None) -> np.ndarray:
    """Read a ``.vts`` file (1-based vertex indices, one a line) as ``(L,) int64`` 0-based.

    Raises :class:`DfmError` naming the file when it is missing, unreadable,
    of the wrong length (the other shapes' landmark count) or indexes a vertex that does
    not exist (:func:`read_index_file`).
    """
    return read_index_file(path, 1, n_vertices, expected_len, "ground-truth", "landmarks", " (as in the other shapes)")


def vts_text(idx0) -> str:
    """The text of a ``.vts`` file (:func:`read_vts`'s inverse): 0-based vertex indices written 1-based, one a line."""
    return "".join(f"{int(i) + 1}\n" for i in idx0)


def mask_text(mask) -> str:
    """The text of a landmark mask file (:func:`read_mask`'s inverse): one ``1`` / ``0`` a line."""
    return "".join("1\n" if m else "0\n" for m in np.asarray(mask, dtype=bool))


def read_mask(path: str, expected_len: int) -> np.ndarray:
    """A landmark mask file (one 0/1 per line, beside its ``.vts``) as ``(L,) bool``.

    Perturbed shapes (holes) lose landmarks; their ``.vts`` keep every line (so
    rows stay paired across shapes) and ``<name>.mask`` / ``<name>.sym.mask`` mark
    with 0 the lines that are no real landmark. Raises :class:`DfmError` on a bad file.
    """
    try:
        vals = np.loadtxt(path, dtype=np.float64, ndmin=1)
    except Exception as e:
        raise DfmError(f"{path}: cannot parse landmark mask ({e})") from None
    if vals.ndim != 1 or len(vals) != expected_len:
        raise DfmError(f"{path}: landmark mask has {vals.size} lines, expected {expected_len} (as its .vts)")
    if not np.all((vals == 0) | (vals == 1)):
        raise DfmError(f"{path}: landmark mask must hold only 0 and 1")
    return vals.astype(bool)


def shape_class(name: str) -> str:
    """A shape's class: its name without trailing digits (TOSCA's ``cat10`` -> ``cat``)."""
    return re.sub(r"\d+$", "", name)


def read_pairs(path: str) -> List[Tuple[str, str]]:
    """Read a pairs file: two shape names per line (whitespace separated)."""
    if not os.path.isfile(path):
        raise DfmError(f"{path}: pairs file is missing")
    pairs = []
    with open(path) as f:
        for ln, line in enumerate(f, 1):
            parts = line.split()
            if not parts or parts[0].startswith("#"):
                continue
            if len(parts) != 2:
                raise DfmError(f"{path}:{ln}: expected two shape names, got {line.strip()!r}")
            pairs.append((parts[0], parts[1]))
    if not pairs:
        raise DfmError(f"{path}: no pairs")
    return pairs


@dataclasses.dataclass(frozen=True)
class GroundTruth:
    """Paired landmark rows for one map from ``src`` to ``tgt`` (0-based vertex indices).

    ``src[i]`` on the source shape corresponds to ``tgt[i]`` on the target.
    """

    src: np.ndarray
    tgt: np.ndarray
    kind: str  # "direct" | "symmetric" | "self_symmetry"


def landmark_subset(n_rows: int, n_keep: int, seed: int = 0) -> np.ndarray:
    """A fixed random subset of template landmark rows, ``(n_rows,) bool`` (for ``ground_truth(rows=...)``).

    ``n_keep`` rows drawn without replacement from ``seed`` (all rows when ``n_keep`` <= 0 or >= ``n_rows``).
    The mean error over these rows is an unbiased estimate of the all-row mean; scoring the same rows on
    every pair and method keeps comparisons paired.
    """
    keep = np.zeros(int(n_rows), bool)
    if n_keep <= 0 or n_keep >= n_rows:
        keep[:] = True
    else:
        keep[np.random.default_rng([int(seed), 1234]).choice(int(n_rows), int(n_keep), replace=False)] = True
    return keep


def _find_mesh_dir(root: str) -> str:
    def has_meshes(d):
        return os.path.isdir(d) and any(f.lower().endswith(MESH_EXTENSIONS) for f in os.listdir(d))

    if not os.path.isdir(root):
        raise DfmError(f"{root}: dataset root does not exist")
    if has_meshes(root):
        return root
    meshy = sorted(os.path.join(root, d) for d in os.listdir(root) if has_meshes(os.path.join(root, d)))
    # the sub-folder with ground truth; an unlabelled collection (no corres/ anywhere) may
    # keep its meshes in a single sub-folder too
    subs = [d for d in meshy if os.path.isdir(os.path.join(d, "corres"))] or meshy
    if len(subs) == 1:
        return subs[0]
    if not subs:
        raise DfmError(f"{root}: no mesh files (.off/.ply/.obj) here or in a sub-folder")
    raise DfmError(f"{root}: several mesh folders ({', '.join(os.path.basename(s) for s in subs)}); pass one")


_FAUST_RE = re.compile(r"^tr_reg_(\d{3})$")


class ShapeDataset:
    """A read-only view of a dataset root; meshes, bases and ground truth load lazily.

    Meshes are loaded as they are on disk (no scale change); eigenbases are
    computed on the mesh scaled to unit total area (so eigenvalues are
    comparable across datasets) and cached by content.
    """

    def __init__(self, root: str, validate: bool = True):
        self.root = os.path.abspath(root)
        self.mesh_dir = _find_mesh_dir(self.root)
        self.corres_dir = os.path.join(self.mesh_dir, "corres")
        self._validate = validate
        files = {}
        for f in sorted(os.listdir(self.mesh_dir)):
            stem, ext = os.path.splitext(f)
            if ext.lower() in MESH_EXTENSIONS:
                files.setdefault(stem, os.path.join(self.mesh_dir, f))
        self._files = files
        self.names: List[str] = sorted(files, key=_natural_key)
        self._n_landmarks: Optional[int] = None

    def __repr__(self):
        return f"ShapeDataset({self.root!r}, {len(self.names)} shapes)"

    def __len__(self):
        return len(self.names)

    def mesh_path(self, name: str) -> str:
        if name not in self._files:
            raise DfmError(f"{self.root}: no shape named {name!r}")
        return self._files[name]

    @functools.lru_cache(maxsize=None)
    def mesh(self, name: str) -> Mesh:
        """The mesh as stored (vertex order kept)."""
        return load_mesh(self.mesh_path(name), validate=self._validate, name=name)

    @functools.lru_cache(maxsize=None)
    def area(self, name: str) -> float:
        return total_area(self.mesh(name))

    @functools.lru_cache(maxsize=None)
    def basis(self, name: str, k: int) -> Basis:
        """The first k eigenpairs of the unit-area-normalised mesh."""
        m = self.mesh(name)
        scaled = m.replace(vertices=m.vertices / np.sqrt(self.area(name)))
        return laplacian_basis(scaled, k)

    def _vts(self, name: str, suffix: str) -> np.ndarray:
        path = os.path.join(self.corres_dir, name + suffix)
        lm = read_vts(path, self.mesh(name).n_vertices, self._n_landmarks)
        if self._n_landmarks is None:
            self._n_landmarks = len(lm)
        return lm

    @functools.lru_cache(maxsize=None)
    def landmarks(self, name: str) -> np.ndarray:
        """``(L,) int64`` 0-based vertex of each template landmark (``corres/<name>.vts``)."""
        return self._vts(name, ".vts")

    @functools.lru_cache(maxsize=None)
    def sym_landmarks(self, name: str) -> np.ndarray:
        """``(L,) int64`` vertex of each mirrored template landmark (``corres/<name>.sym.vts``)."""
        return self._vts(name, ".sym.vts")

    @functools.lru_cache(maxsize=None)
    def landmark_mask(self, name: str, sym: bool = False) -> np.ndarray:
        """``(L,) bool``: which lines of ``<name>.vts`` (``sym``: ``.sym.vts``) are real
        landmarks; all True unless a ``.mask`` / ``.sym.mask`` file says otherwise."""
        lm = self.sym_landmarks(name) if sym else self.landmarks(name)
        path = os.path.join(self.corres_dir, name + (".sym.mask" if sym else ".mask"))
        return read_mask(path, len(lm)) if os.path.isfile(path) else np.ones(len(lm), bool)

    def has_symmetry(self, name: str) -> bool:
        return os.path.isfile(os.path.join(self.corres_dir, name + ".sym.vts"))

    def has_landmarks(self, name: str) -> bool:
        """Whether the shape has ground truth (``corres/<name>.vts``); nothing is read."""
        return os.path.isfile(os.path.join(self.corres_dir, name + ".vts"))

    # ---- ground truth -------------------------------------------------------------
    def ground_truth(self, src: str, tgt: str, kind: str, rows: Optional[np.ndarray] = None) -> GroundTruth:
        """Landmark pairs for the map ``src -> tgt`` of the given kind.

        ``kind``: ``"direct"`` (``src.vts`` with ``tgt.vts``), ``"symmetric"``
        (``src.vts`` with ``tgt.sym.vts``) or ``"self_symmetry"`` (``src.vts``
        with ``src.sym.vts``; ``tgt`` must equal ``src``). Lines masked out on
        either side (:meth:`landmark_mask`) are dropped; ``rows`` (``(L,) bool``)
        optionally keeps only some template lines.
        """
        if kind == "direct":
            s, t, mt = self.landmarks(src), self.landmarks(tgt), self.landmark_mask(tgt)
        elif kind == "symmetric":
            s, t, mt = self.landmarks(src), self.sym_landmarks(tgt), self.landmark_mask(tgt, sym=True)
        elif kind == "self_symmetry":
            if src != tgt:
                raise ValueError("self_symmetry ground truth needs src == tgt")
            s, t, mt = self.landmarks(src), self.sym_landmarks(src), self.landmark_mask(src, sym=True)
        else:
            raise ValueError(f"unknown ground-truth kind {kind!r}")
        keep = self.landmark_mask(src) & mt
        if rows is not None:
            rows = np.asarray(rows, dtype=bool)
            if rows.shape != keep.shape:
                raise DfmError(f"rows mask has shape {rows.shape}, the ground truth has {keep.shape[0]} rows")
            keep = keep & rows
        if keep.all():
            return GroundTruth(s, t, kind)
        return GroundTruth(s[keep], t[keep], kind)

    def gt_fmap(self, src: str, tgt: str, kind: str, k: int) -> np.ndarray:
        """Ground-truth functional map ``C_src->tgt`` ``(k, k) float64`` (docs/method.md §3, Ground truth)."""
        gt = self.ground_truth(src, tgt, kind)
        return fmap_from_landmarks(self.basis(src, k).evecs, self.basis(tgt, k).evecs, gt.src, gt.tgt)

    def gt_p2p(self, src: str, tgt: str, kind: str) -> np.ndarray:
        """A full vertex map ``src -> tgt`` ``(n_src,)`` from the ground-truth landmarks.

        Landmark vertices take their (first listed) ground-truth image; other
        vertices take the image of their nearest landmark vertex (Euclidean).
        """
        from scipy.spatial import cKDTree

        gt = self.ground_truth(src, tgt, kind)
        verts = self.mesh(src).vertices
        uniq, first = np.unique(gt.src, return_index=True)
        nearest = cKDTree(verts[uniq]).query(verts)[1]
        return gt.tgt[first][nearest]

    # ---- splits and pairs -----------------------------------------------------------
    def split(self, which: str) -> List[str]:
        """Shape names of ``"train"``, ``"test"``, ``"all"``, or the model-selection halves
        of the training split, ``"fit"`` and ``"val"``.

        ``train`` is ``train.txt`` when the root has one; otherwise FAUST_r's protocol on
        FAUST_r names (``tr_reg_000``-``079``); otherwise every shape not in ``test.txt`` (with
        no split file at all: every shape). ``test`` is ``test.txt``, or FAUST_r's ``080``-``099``.

        ``val`` is ``val.txt`` when the root has one; otherwise, on FAUST_r names, the
        training shapes ``tr_reg_070``-``079`` (one held-out person, all ten poses, as the
        test split holds out people); on any other dataset, every 8th training shape
        (natural order, starting with the 8th), and the last one when the training split has
        3 to 7 shapes (so a small collection still holds one back). ``fit`` is the rest of
        ``train``. Model selection reads ``val``; the test split is never used for it.
        """
        if which == "all":
            return list(self.names)
        if which in ("fit", "val"):
            train = self.split("train")
            val = self._split_file("val")
            if val is None:
                ids = [_FAUST_RE.match(n) for n in train]
                if train and all(ids):
                    val = [n for n, m in zip(train, ids) if 70 <= int(m.group(1)) < 80]
                else:
                    val = train[7::8] or (train[-1:] if len(train) >= 3 else [])
            vs = set(val)
            out = [n for n in train if n in vs] if which == "val" else [n for n in train if n not in vs]
            if not out:
                raise DfmError(f"{self.root}: split {which!r} is empty (training split has {len(train)} shapes)")
            return out
        if which not in ("train", "test"):
            raise DfmError(f"unknown split {which!r}: expected train, test, all, fit or val")
        names = self._split_file(which)
        if names is not None:
            return names
        nums = [_FAUST_RE.match(n) for n in self.names]
        if self.names and all(nums):
            ids = {n: int(m.group(1)) for n, m in zip(self.names, nums)}
            return [n for n in self.names if (ids[n] < 80) == (which == "train")]
        if which == "train":  # every shape the test split does not list (no split file: all of them)
            test = set(self._split_file("test") or ())
            names = [n for n in self.names if n not in test]
            if names:
                return names
        raise DfmError(
            f"{self.root}: no {which}.txt split file, and the shape names do not follow FAUST_r's protocol"
        )

    def _split_file(self, which: str) -> Optional[List[str]]:
        for base in (self.root, self.mesh_dir):
            path = os.path.join(base, f"{which}.txt")
            if os.path.isfile(path):
                with open(path) as f:
                    names = [ln.strip() for ln in f if ln.strip() and not ln.startswith("#")]
                missing = [n for n in names if n not in self._files]
                if missing:
                    raise DfmError(f"{path}: names with no mesh: {', '.join(missing[:5])}")
                return names
        return None

    def pairs(self, spec: str) -> List[Tuple[str, str]]:
        """Pairs from a spec: ``"test"``/``"train"``/``"all"``/``"fit"``/``"val"`` (all ordered pairs
        of distinct shapes of that split), ``"<split>_self"`` (each shape of the split with itself:
        the self-pairs that the 400-pair convention adds to FAUST_r's 380) or a path to a pairs file."""
        splits = ("train", "test", "all", "fit", "val")
        if spec in splits:
            names = self.split(spec)
            return [(a, b) for a, b in itertools.permutations(names, 2)]
        if spec.endswith("_self") and spec[: -len("_self")] in splits:
            return [(a, a) for a in self.split(spec[: -len("_self")])]
        pairs = read_pairs(spec)
        for a, b in pairs:
            self.mesh_path(a)
            self.mesh_path(b)
        return pairs


def _natural_key(s: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def link_shape(ds: "ShapeDataset", name: str, shapes_dir: str, mesh: bool = True, labels: bool = True,
               as_name: Optional[str] = None) -> None:
    """Link shape ``name`` of ``ds`` into another root's ``shapes_dir`` (symbolic links to the real
    files, nothing copied; an existing link is replaced): its mesh (``mesh``) and its ``corres/``
    files (``labels``), the latter renamed to ``as_name`` when given (a deformed copy that keeps
    the source's vertices keeps its ground truth)."""
    os.makedirs(os.path.join(shapes_dir, "corres"), exist_ok=True)

    def link(src, dst):
        if os.path.lexists(dst):
            os.remove(dst)
        os.symlink(os.path.realpath(src), dst)

    if mesh:
        path = ds.mesh_path(name)
        link(path, os.path.join(shapes_dir, os.path.basename(path)))
    if labels and os.path.isdir(ds.corres_dir):
        for f in sorted(os.listdir(ds.corres_dir)):
            if f.split(".")[0] == name:
                link(os.path.join(ds.corres_dir, f), os.path.join(shapes_dir, "corres", (as_name or name) + f[len(name):]))
