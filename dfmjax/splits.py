"""Named development splits that hold out what the standard splits do not (poses, species).

``python -m dfmjax.splits <split> <part>`` prints one part as a comma-separated list, for
``experiments/make_subset.py``'s ``--train/--val/--test`` flags.

- ``faust``: the paper's FAUST_r split: fit tr_reg_000-069, validation 070-079, test 080-099
  (for carving an unlabelled copy of the standard split, ``--notrain_labels``).
- ``faust_unseen_poses``: FAUST_r names ``tr_reg_<subject><pose>``. Training: subjects 0-6 in
  poses 0-6; validation: subject 7 (all poses); test: subjects 8-9 (all poses). Poses 7-9
  (:data:`UNSEEN_POSES`) are never trained on.
- ``tosca_unseen_species``: TOSCA_animals. Training: the lower-numbered half of the cats,
  dogs and wolves (the shapes ``tosca_animals_*`` trains on for those species); test: the
  horses and centaurs of that split's test half, whose labels are read only for scoring.
"""

from __future__ import annotations

import itertools
import re
import sys
from typing import Dict, List, Tuple

UNSEEN_POSES = (7, 8, 9)

_TOSCA_TRAIN = ["cat0", "cat1", "cat2", "cat3", "cat4", "cat5", "dog0", "dog1", "dog2", "dog3", "dog5", "wolf0"]
_TOSCA_TEST = ["centaur3", "centaur4", "centaur5", "horse10", "horse14", "horse15", "horse17"]


def faust_name(subject: int, pose: int) -> str:
    return f"tr_reg_{10 * subject + pose:03d}"


def faust_pose(name: str) -> int:
    """The pose index (0-9) of a FAUST_r name ``tr_reg_<subject><pose>``."""
    m = re.fullmatch(r"tr_reg_(\d{3})", name)
    if not m:
        raise ValueError(f"{name!r} is not a FAUST_r name tr_reg_XXX")
    return int(m.group(1)) % 10


def _faust(subjects) -> List[str]:
    return [faust_name(s, p) for s in subjects for p in range(10)]


SPLITS: Dict[str, Dict[str, List[str]]] = {
    "faust": {"fit": _faust(range(7)), "val": _faust([7]), "test": _faust([8, 9])},
    "faust_unseen_poses": {
        "fit": [faust_name(s, p) for s in range(7) for p in range(10) if p not in UNSEEN_POSES],
        "val": _faust([7]),
        "test": _faust([8, 9]),
    },
    "tosca_unseen_species": {"fit": _TOSCA_TRAIN, "val": [], "test": _TOSCA_TEST},
}


def part(split: str, which: str) -> List[str]:
    """Shape names of ``which`` in ``"fit"``, ``"val"``, ``"train"`` (fit + val), ``"test"``."""
    if split not in SPLITS:
        raise KeyError(f"unknown split {split!r}: expected one of {sorted(SPLITS)}")
    s = SPLITS[split]
    if which == "train":
        return s["fit"] + s["val"]
    if which not in s:
        raise KeyError(f"unknown part {which!r}: expected fit, val, train or test")
    return list(s[which])


def pose_pairs(names: List[str]) -> Dict[str, List[Tuple[str, str]]]:
    """Ordered pairs of distinct shapes of ``names`` by pose novelty: ``"unseen"`` (both in an
    unseen pose), ``"cross"`` (one seen, one unseen, either order), ``"seen"`` (both seen)."""
    out = {"unseen": [], "cross": [], "seen": []}
    for a, b in itertools.permutations(names, 2):
        n = (faust_pose(a) in UNSEEN_POSES) + (faust_pose(b) in UNSEEN_POSES)
        out[("seen", "cross", "unseen")[n]].append((a, b))
    return out


def thin(pairs: List[Tuple[str, str]], n: int) -> List[Tuple[str, str]]:
    """Every ``len/n``-th pair (deterministic, spread over the list), at most ``n`` of them."""
    if n <= 0 or len(pairs) <= n:
        return list(pairs)
    step = len(pairs) / n
    return [pairs[int(i * step)] for i in range(n)]


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit("usage: python -m dfmjax.splits <split> <fit|val|train|test>")
    print(",".join(part(sys.argv[1], sys.argv[2])))
