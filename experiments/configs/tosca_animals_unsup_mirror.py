"""TOSCA_animals without labels: the unsupervised mirror-branch recipe on five species.

``tosca_horses_unsup_mirror.py``'s recipe (DiffusionNet CPU on WKS, ``loss="unsupervised"``,
``branches="mirror"``, k = 30, 4 pairs a step) on the training half of every species, with
pairs drawn within a species only (``pair_groups="class"``: a cat is never matched to a
dog). TOSCA_animals ships test pairs but no train/test split; ``runs/tosca_animals_split``
is carved with

  python experiments/make_subset.py --data_root ../shared/data/TOSCA_animals --notrain_labels \\
      --train cat0,cat1,cat2,cat3,cat4,cat5,centaur0,centaur1,centaur2,dog0,dog1,dog2,dog3,dog5,horse0,horse5,horse6,horse7,wolf0 \\
      --test cat6,cat7,cat8,cat9,cat10,centaur3,centaur4,centaur5,dog6,dog7,dog8,dog10,horse10,horse14,horse15,horse17,wolf1,wolf2 \\
      --out runs/tosca_animals_split

(the lower-numbered half of each species trains, the horses as in the paper's horse
experiment; no ground-truth file of a training shape is even linked), and scored on the
26 listed test pairs between two test shapes (``runs/tosca_animals_split/test_pairs.txt``).
wolf0 is the only training wolf, so no pair draws it: the wolf test pair is matched by a
model that never trained on a wolf pair."""

import dataclasses
import os

from dfmjax.cli import load_config_file
from dfmjax.train import TrainConfig


def get_config() -> TrainConfig:
    here = os.path.dirname(os.path.abspath(__file__))
    base = load_config_file(os.path.join(here, "tosca_horses_unsup_mirror.py"))
    return dataclasses.replace(base, data_root="runs/tosca_animals_split", pair_groups="class", steps=800)
