"""Checkpoints shipped inside the package (``pip install`` is enough: no clone, no download).

Each registered model is a training workdir (``config.json`` + ``checkpoints/<step>/``) stored as
package data in ``dfmjax/pretrained/<folder>/``; :func:`checkpoint_path` returns that folder, which
:meth:`dfmjax.inference.Matcher.from_checkpoint` (and every script's ``--checkpoint``) reads.
``dfmjax.inference.Matcher.pretrained(name)`` does both. What each model expects as input:
:data:`MODELS` and ``dfmjax/pretrained/README.md``.

Names: the registered models (:data:`MODELS`) and aliases (:data:`ALIASES`); ``"faust"`` is the
default model for human shapes and may be re-pointed at a newer model without breaking callers.

:func:`resolve_checkpoint` is the one place that turns a ``--checkpoint`` value (a shipped model's
name, a training workdir or its ``checkpoints/<step>`` folder) into a checkpoint step; it lives here,
not in :mod:`dfmjax.checkpoint`, because it looks only at files (no JAX, no orbax), so the scripts'
checks (:mod:`dfmjax.preflight`) and the loader (:func:`dfmjax.checkpoint.validate_checkpoint`)
share it.
"""

from __future__ import annotations

import json
import os
from typing import Dict, List, Optional, Tuple

from dfmjax.candidates import CandidateConfig
from dfmjax.errors import CheckpointError, DfmError
from dfmjax.refine import preset

__all__ = ["MODELS", "ALIASES", "DEFAULT", "resolve", "checkpoint_path", "available", "describe",
           "default_refinement", "matcher_defaults", "shipped_name", "committed_steps", "resolve_checkpoint"]

_HERE = os.path.dirname(os.path.abspath(__file__))

# name -> folder (under dfmjax/pretrained/), the training data, and what a user must feed it
MODELS: Dict[str, Dict[str, str]] = {
    "faust_xyz": {
        "folder": "faust_xyz",
        "trained_on": "FAUST_r train split (tr_reg_000-079), 2,000 steps (benchmarks/checkpoints/faust)",
        "inputs": ("xyz coordinates (DiffusionNet CPU preset, k = 30): human meshes in FAUST_r's frame "
                   "(upright, y up, x lateral); any scale, position and vertex count (shapes are scaled to unit "
                   "area and centred); not invariant to rotations off the vertical axis"),
    },
    "faust_wks": {
        "folder": "faust_wks",
        "trained_on": ("FAUST_r training shapes tr_reg_000-069 (070-079 held out for model selection), 2,000 "
                       "steps (benchmarks/runs/faust_wks, experiments/configs/faust_wks.py)"),
        "inputs": ("intrinsic input: WKS from the shape's own eigenbasis fed to the DiffusionNet CPU preset "
                   "(k = 30); any rotation, position, scale, face winding and vertex count; meant for "
                   "near-isometric humans (a closed, manifold, single-component mesh works best)"),
    },
    "faust_wks_point_all": {
        "folder": "faust_wks_point_all",
        "trained_on": ("FAUST_r training split tr_reg_000-079, 10,000 steps with the point loss at weight 3: "
                       "faust_wks_point's settings, chosen on the validation split, retrained on every training "
                       "shape (step 10,000 of benchmarks/runs/faust_wks_point_10k_all, "
                       "experiments/configs/faust_wks_point_10k_all.py)"),
        "inputs": ("as faust_wks (WKS input, DiffusionNet CPU preset, k = 30): human meshes in any rotation, "
                   "position, scale, face winding and vertex count; refined with the guided preset, and each "
                   "map chosen between the network's and the axiomatic one by a label-free energy"),
        "refinement": "guided",
        "candidates": "axiomatic",
    },
    "faust_wks_point": {
        "folder": "faust_wks_point",
        "trained_on": ("FAUST_r training shapes tr_reg_000-069 (070-079 held out for model selection), 10,000 "
                       "steps with the point loss at weight 3 (step 10,000 of benchmarks/runs/faust_wks_point_10k, "
                       "experiments/configs/faust_wks_point_10k.py)"),
        "inputs": ("as faust_wks (WKS input, DiffusionNet CPU preset, k = 30); its features are trained for "
                   "feature-guided refinement: use refinement=Matcher.GUIDED (RefineConfig(step=5, feature_weight=0.5, "
                   "self_feature_weight=1.0, involutive_self=True, pair_consensus=('symmetric',))) and, for maps "
                   "without refinement, readout_feature_weight=0.5; on the stress sets only rotated and re-meshed "
                   "copies were measured (within 4% of the upright shapes, benchmarks/results/generalisation.md)"),
    },
}

# the validated defaults of a model that says nothing: the paper's ZoomOut, no candidate
_DEFAULTS = {"refinement": "paper", "candidates": "none"}
for _m in ("faust_wks_point",):
    MODELS[_m].update(refinement="guided")

# alias -> registered name
ALIASES: Dict[str, str] = {"faust": "faust_wks_point_all"}

DEFAULT = "faust"


def resolve(name: str) -> str:
    """The registered model a name or alias stands for (raises :class:`DfmError` for an unknown name)."""
    seen = []
    while name in ALIASES and name not in seen:
        seen.append(name)
        name = ALIASES[name]
    if name not in MODELS:
        raise DfmError(f"unknown pretrained model {seen[0] if seen else name!r}; available: {', '.join(available())}")
    return name


def checkpoint_path(name: str = DEFAULT) -> str:
    """The folder of a shipped checkpoint (a training workdir), for ``Matcher.from_checkpoint``."""
    folder = os.path.join(_HERE, MODELS[resolve(name)]["folder"])
    if not os.path.isfile(os.path.join(folder, "config.json")) or not os.path.isdir(os.path.join(folder, "checkpoints")):
        raise DfmError(f"pretrained model {name!r}: {folder} is missing its files (package data not installed?)")
    return folder


def available() -> List[str]:
    """Every accepted name: registered models and aliases, sorted."""
    return sorted(set(MODELS) | set(ALIASES))


def shipped_name(value: str) -> Optional[str]:
    """The shipped model a ``--checkpoint`` value names (``None`` for a path that exists, or no such name)."""
    if value and not os.path.exists(value) and value in available():
        return value
    return None


def committed_steps(ckpt_dir: str) -> List[int]:
    """The step folders of ``<workdir>/checkpoints`` (digits only: orbax's temporaries are not steps)."""
    if not os.path.isdir(ckpt_dir):
        return []
    return sorted(int(d) for d in os.listdir(ckpt_dir) if d.isdigit() and os.path.isdir(os.path.join(ckpt_dir, d)))


def resolve_checkpoint(path: str, flag: Optional[str] = "--checkpoint") -> Tuple[str, str, int]:
    """``(workdir, step folder, step)`` of a checkpoint: a shipped model's name (its package
    folder, latest step), a training workdir (its latest step) or a ``<workdir>/checkpoints/<step>``
    folder.

    Only looks at files (no JAX, no orbax), so a missing or mistyped checkpoint is refused at
    once with :class:`~dfmjax.errors.CheckpointError`: no such folder, no such step (naming the
    steps there are), no or unreadable ``config.json``, no committed step. The message reads
    ``<what> (<flag>): <path>: <why>``, or ``<what> (<path>): <why>`` with ``flag=None`` (a
    library call, no flag to name)."""

    def bad(what: str, why: str) -> CheckpointError:
        return CheckpointError(f"{what} ({flag}): {path}: {why}" if flag else f"{what} ({path}): {why}")

    if not path:
        raise CheckpointError(f"missing flag ({flag}): a training workdir is required" if flag else
                              "checkpoint not found: no path given")
    if shipped_name(path):
        path = checkpoint_path(path)
    p = os.path.abspath(path)
    if not os.path.exists(p):
        parent = os.path.dirname(p)
        if os.path.basename(parent) == "checkpoints" and os.path.basename(p).isdigit() and os.path.isdir(parent):
            have = committed_steps(parent)
            raise bad("checkpoint step missing", f"no step {os.path.basename(p)}; the run holds "
                      + (f"steps {', '.join(map(str, have))}" if have else "no committed step"))
        raise bad("checkpoint not found", "no such folder")
    if not os.path.isdir(p):
        raise bad("not a checkpoint", "a file; pass the training workdir")
    if (os.path.basename(os.path.dirname(p)) == "checkpoints" and os.path.basename(p).isdigit()
            and not os.path.isfile(os.path.join(p, "config.json"))):
        return os.path.dirname(os.path.dirname(p)), p, int(os.path.basename(p))
    cfg_path = os.path.join(p, "config.json")
    if not os.path.isfile(cfg_path):
        raise bad("not a dfmjax checkpoint", "no config.json (pass the training workdir)")
    try:
        with open(cfg_path) as f:
            json.load(f)
    except (OSError, ValueError) as e:
        raise CheckpointError(f"unreadable training config ({cfg_path}): not valid JSON ({e})") from None
    have = committed_steps(os.path.join(p, "checkpoints"))
    if not have:
        raise bad("no checkpoint yet", "the workdir holds no committed checkpoint step")
    return p, os.path.join(p, "checkpoints", str(have[-1])), have[-1]


def describe(name: str = DEFAULT) -> str:
    """One line: the model a name resolves to and the inputs it expects."""
    real = resolve(name)
    alias = f"{name} -> " if real != name else ""
    return f"{alias}{real}: {MODELS[real]['inputs']}"


def default_refinement(name: str = DEFAULT) -> str:
    """The refinement preset (:data:`dfmjax.refine.PRESETS`) validated for a model."""
    return MODELS[resolve(name)].get("refinement", _DEFAULTS["refinement"])


def matcher_defaults(name: str = DEFAULT, refinement: Optional[str] = None) -> Dict:
    """:class:`dfmjax.inference.Matcher` keyword arguments of a model's validated default path:
    its refinement preset (or ``refinement``, a preset name, when given) and its candidates
    (:class:`dfmjax.candidates.CandidateConfig` for ``"axiomatic"``, else none)."""
    info = MODELS[resolve(name)]
    refinement = refinement or info.get("refinement", _DEFAULTS["refinement"])
    cfg = preset(refinement)
    kw = {"refinement": cfg} if cfg is not None else {"k_refine": 0}
    if info.get("candidates", _DEFAULTS["candidates"]) == "axiomatic":
        kw["candidates"] = CandidateConfig()
    return kw
