"""The refinement flags every command shares (``dfmjax-match``, ``experiments/evaluate.py``, ...).

One preset flag, ``--refinement paper|fast|guided|none`` (:data:`dfmjax.refine.PRESETS`), and one
name per option on top of it. Unset, a shipped model (``--checkpoint faust``) gets its validated
default path (:func:`dfmjax.pretrained.matcher_defaults`: its preset and its candidates) and a
training workdir the paper's ZoomOut; every option given replaces that field of the preset.
"""

from __future__ import annotations

import dataclasses
from typing import Dict

from absl import flags

from dfmjax import preflight, pretrained
from dfmjax.candidates import CandidateConfig
from dfmjax.refine import PRESETS, RefineConfig, preset

__all__ = ["define_flags", "matcher_kwargs", "registered_name"]

_FIELDS = (("k_refine", "k_end"), ("refine_step", "step"), ("refine_samples", "n_samples"),
           ("feature_weight", "feature_weight"), ("self_feature_weight", "self_feature_weight"),
           ("involutive_self", "involutive_self"), ("symmetric", "symmetric"))


def define_flags() -> None:
    """Define the shared flags (once per process)."""
    if "refinement" in flags.FLAGS:
        return
    flags.DEFINE_enum("refinement", None, list(PRESETS), "Refinement preset (dfmjax.refine.PRESETS): paper "
                      "(ZoomOut 30->100 step 1), fast, guided (chosen on validation for the point-loss models), none. "
                      "Default: the shipped model's validated setting (faust: guided), paper for a workdir.")
    flags.DEFINE_enum("candidates", None, ["axiomatic", "none"], "Also refine the axiomatic map (WKS + orientation "
                      "term) and keep per map the one with the lower label-free energy (dfmjax.candidates). "
                      "Default: the shipped model's setting (faust: axiomatic), none for a workdir.")
    flags.DEFINE_integer("k_refine", None, "ZoomOut's final basis size (0: no refinement); default the preset's (100).")
    flags.DEFINE_integer("refine_step", None, "Eigenfunctions ZoomOut adds per iteration; default the preset's.")
    flags.DEFINE_integer("refine_samples", None, "ZoomOut iterates on this many farthest-point samples per shape "
                         "(0: every vertex); default the preset's.")
    flags.DEFINE_float("feature_weight", None, "Feature-guided ZoomOut: weight of the per-vertex features "
                       "(RefineConfig.feature_weight; 0: plain ZoomOut); default the preset's.")
    flags.DEFINE_float("self_feature_weight", None, "The self-symmetry maps' own feature weight; default the preset's.")
    flags.DEFINE_bool("involutive_self", None, "Keep the self-symmetry maps involutions while refining them.")
    flags.DEFINE_enum("symmetric", None, ["zoomout", "direct_then_self", "self_then_direct"],
                      "Symmetric maps refined on their own or composed (RefineConfig.symmetric).")
    flags.DEFINE_list("pair_consensus", None, "Map kinds (direct, symmetric, self) re-chosen after refinement as the medoid "
                      "of the pair's routes (RefineConfig.pair_consensus); default the preset's.")


registered_name = pretrained.shipped_name  # the shipped model a --checkpoint value names (None: a path)


def matcher_kwargs(FLAGS, checkpoint: str) -> Dict:
    """:class:`dfmjax.inference.Matcher` keyword arguments from the shared flags.

    Raises ``ValueError`` naming the flag for a combination that cannot be honoured."""
    name = registered_name(checkpoint)
    if name is not None:
        kw = pretrained.matcher_defaults(name, FLAGS.refinement)
    else:
        cfg = preset(FLAGS.refinement or "paper")
        kw = {"refinement": cfg} if cfg is not None else {"k_refine": 0}
    if FLAGS.candidates is not None:
        kw.pop("candidates", None)
        if FLAGS.candidates == "axiomatic":
            kw["candidates"] = CandidateConfig()
    base = kw.get("refinement")
    over = {field: getattr(FLAGS, flag) for flag, field in _FIELDS if getattr(FLAGS, flag) is not None}
    if FLAGS.pair_consensus is not None:
        over["pair_consensus"] = tuple(FLAGS.pair_consensus)
    if over.get("k_end") == 0:
        return {k: v for k, v in kw.items() if k != "refinement"} | {"k_refine": 0}
    if over:
        if base is None:
            raise ValueError(f"--refinement none refines nothing; --{next(f for f, g in _FIELDS if g in over)} "
                             "needs a refinement")
        kw["refinement"] = dataclasses.replace(base, **over)
    return kw


def checked_kwargs(FLAGS, checkpoint: str) -> Dict:
    """:func:`matcher_kwargs` after checking each shared flag's value: bad input is one
    :func:`dfmjax.preflight.problem` naming the flag (no JAX, nothing read)."""
    for flag, lo, why in (("k_refine", 0, "0 turns refinement off"), ("refine_samples", 0, "0 iterates on every vertex"),
                          ("refine_step", 1, None)):
        if getattr(FLAGS, flag) is not None:
            preflight.check_int(f"--{flag}", getattr(FLAGS, flag), lo, **({"why": why} if why else {}))
    for flag in ("feature_weight", "self_feature_weight"):
        if getattr(FLAGS, flag) is not None:
            preflight.check_float(f"--{flag}", getattr(FLAGS, flag), 0, why="0 is the paper's ZoomOut")
    if FLAGS.pair_consensus is not None:
        FLAGS.pair_consensus = list(preflight.check_pair_consensus("--pair_consensus", FLAGS.pair_consensus,
                                                                   FLAGS.symmetric or "zoomout"))
    try:
        return matcher_kwargs(FLAGS, checkpoint)
    except ValueError as e:
        raise preflight.problem("bad flags", "--refinement", str(e)) from None


def describe(kw: Dict) -> str:
    """One line: the refinement and the candidates the keyword arguments ask for."""
    rc = kw.get("refinement")
    if rc is None:
        return "no refinement"
    name = next((n for n, p in PRESETS.items() if p == rc), None)
    what = name or ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(rc).items()
                             if v != getattr(RefineConfig(), k))
    cand = " + axiomatic candidates, per map the lower label-free energy" if kw.get("candidates") else ""
    return f"refinement {what}{cand}"
