r"""The match command: two meshes in; point maps as text, a colour-transfer PNG and coloured PLY meshes out.

Installed as ``dfmjax-match`` (``pip install`` is enough; the default model is shipped as package
data) and run by ``experiments/match.py``::

  dfmjax-match --source a.off --target b.off --out_dir matches/            # shipped model "faust"
  dfmjax-match --checkpoint runs/faust_cpu --source a.off --target b.off   # a training workdir

``--checkpoint`` is a training workdir, its ``checkpoints/<step>`` folder, or the name of a shipped
model (:mod:`dfmjax.pretrained`; default ``faust``). Writes into ``--out_dir``, with ``<a>``/``<b>``
the file stems of source and target (``<name>.source``/``<name>.target`` when both are alike):

* ``<a>__<b>.direct.txt``, ``<a>__<b>.symmetric.txt``: for every vertex of a, a 0-based vertex of b
  (``p2p_ab``; ZoomOut-refined, unrefined under ``raw/``); ``<a>.self_symmetry.txt``,
  ``<b>.self_symmetry.txt``: each shape's own reflectional symmetry (``(n,)`` indices into itself);
* ``<a>__<b>.png``: b coloured by position, a coloured through the direct and the symmetric map,
  and each shape coloured through its own symmetry;
* coloured PLY meshes (binary, per-vertex RGB; MeshLab, Blender open them), the source coloured by
  a smooth function of position (:func:`dfmjax.viz.vertex_colors`) and the target coloured by the
  colours pulled back through the maps ``b -> a`` (``colors_a[p2p_ba]``): ``<a>.ply``,
  ``<a>__<b>.direct.ply``, ``<a>__<b>.symmetric.ply`` (both: the target), ``<a>.self_symmetry.ply``
  (a coloured through its symmetry), and ``<b>.ply``, ``<b>.self_symmetry.ply`` likewise for b.

Every input (flags, the output folder, both meshes, the checkpoint and its fit to its config, the
meshes' vertex counts against the basis sizes) is checked before any work, so bad input is one
``error:`` line, exit status 2, and nothing written.
"""

from __future__ import annotations

import os
import sys
from typing import Dict, List, Optional, Tuple

__all__ = ["define_flags", "resolve_checkpoint", "output_stems", "write_outputs", "main", "run"]


def define_flags() -> None:
    """Define the command's absl flags (once; called by :func:`run` and ``experiments/match.py``)."""
    from absl import flags

    if "source" in flags.FLAGS:
        return
    flags.DEFINE_string("checkpoint", "faust", "Training workdir, its checkpoints/<step> folder, or a shipped "
                        "model's name (dfmjax.pretrained; default: faust).")
    flags.DEFINE_string("source", None, "Source mesh a (.off/.ply/.obj). Required.")
    flags.DEFINE_string("target", None, "Target mesh b. Required.")
    flags.DEFINE_string("out_dir", "matches", "Output folder.")
    flags.DEFINE_integer("k_refine", 100, "ZoomOut's final basis size (0: no refinement).")
    flags.DEFINE_integer("refine_samples", 0, "ZoomOut's iterations on this many farthest-point samples per shape "
                         "(0: every vertex, the paper's protocol; 2000: as Matcher.FAST, several times faster).")
    flags.DEFINE_integer("refine_step", 1, "Eigenfunctions ZoomOut adds per iteration (1: the paper's protocol; "
                         "5: as Matcher.FAST, as accurate on the validation split with 5x fewer iterations).")
    flags.DEFINE_float("feature_weight", 0.0, "Feature-guided ZoomOut: weight of the network's per-vertex features "
                       "in every point-map step (0: the paper's ZoomOut; 0.5 with --refine_step 5: chosen on "
                       "validation, 1.66 / 2.88 / 2.59 on FAUST_r's 380 test pairs against 1.90 / 3.03 / 2.62).")
    flags.DEFINE_float("self_feature_weight", None, "The self-symmetry maps' own --feature_weight "
                       "(RefineConfig.self_feature_weight; unset: --feature_weight; 1.0 for faust_wks_point).")
    flags.DEFINE_bool("involutive_self", False, "Keep the self-symmetry maps involutions while refining them "
                      "(RefineConfig.involutive_self).")
    flags.DEFINE_list("pair_consensus", [], "Map kinds (direct, symmetric) re-chosen after refinement as the "
                      "medoid of the routes the pair's own maps give (RefineConfig.pair_consensus); empty: off.")
    flags.DEFINE_integer("up_axis", 1, "Vertical axis of the meshes, for the figure (0 = x, 1 = y, 2 = z; FAUST_r: 1).")
    flags.DEFINE_bool("ply", True, "Also write the colour transfer as coloured PLY meshes.")


def resolve_checkpoint(value: str) -> str:
    """A ``--checkpoint`` value as a folder: an existing path as is, else a shipped model's folder.

    A value that is neither (no such path and no registered name) is returned unchanged, so the
    checkpoint check names it."""
    if value and not os.path.exists(value):
        from dfmjax import pretrained

        if value in pretrained.available():
            return pretrained.checkpoint_path(value)
    return value


def output_stems(a, b) -> Tuple[str, str]:
    """File stems of the two shapes: their names, or, when both are called alike (the same file
    name in two folders), ``<name>.source`` and ``<name>.target`` so neither overwrites the other."""
    if a.name != b.name:
        return a.name, b.name
    return f"{a.name}.source", f"{b.name}.target"


def write_outputs(a, b, result, out_dir: str, stems: Optional[Tuple[str, str]] = None, up_axis: int = 1,
                  ply: bool = True) -> Dict[str, List[str]]:
    """Write the point maps, the PNG and (``ply``) the coloured PLYs of one match (names: module docstring).

    Args:
      a, b: source and target :class:`~dfmjax.mesh.Mesh`.
      result: their :class:`~dfmjax.inference.MatchResult` (all six point maps).
      stems: file stems of a and b (default :func:`output_stems`).

    Returns:
      ``{"maps": [...], "png": [...], "ply": [...]}``, the files written.
    """
    from dfmjax.evaluation import save_point_map
    from dfmjax.viz import plot_color_transfer, vertex_colors, write_ply

    sa, sb = stems or output_stems(a, b)
    written = {"maps": [], "png": [], "ply": []}
    maps = result.refined if result.refined else result.raw
    for stage, d in (("raw", result.raw), ("refined", result.refined)):
        if not d:
            continue
        folder = os.path.join(out_dir, "raw") if stage == "raw" else out_dir
        os.makedirs(folder, exist_ok=True)
        for fname, key in ((f"{sa}__{sb}.direct.txt", "direct_ab"), (f"{sa}__{sb}.symmetric.txt", "symmetric_ab"),
                           (f"{sa}.self_symmetry.txt", "self_a"), (f"{sb}.self_symmetry.txt", "self_b")):
            save_point_map(os.path.join(folder, fname), d[key])
            written["maps"].append(os.path.join(folder, fname))
    cb, ca = vertex_colors(b.vertices), vertex_colors(a.vertices)
    png = os.path.join(out_dir, f"{sa}__{sb}.png")
    plot_color_transfer(png, [
        (b, cb, f"{sb} (target)"),
        (a, cb[maps["direct_ab"]], f"{sa}: direct"),
        (a, cb[maps["symmetric_ab"]], f"{sa}: symmetric"),
        (a, ca[maps["self_a"]], f"{sa}: self-symmetry"),
        (b, cb[maps["self_b"]], f"{sb}: self-symmetry"),
    ], up_axis=up_axis)
    written["png"].append(png)
    if ply:
        # source coloured by position; the target (and each shape's mirror) by colours pulled back
        for fname, mesh, colors, what in (
                (f"{sa}.ply", a, ca, f"{sa} coloured by position"),
                (f"{sa}__{sb}.direct.ply", b, ca[maps["direct_ba"]], f"{sb} coloured through the direct map from {sa}"),
                (f"{sa}__{sb}.symmetric.ply", b, ca[maps["symmetric_ba"]],
                 f"{sb} coloured through the symmetric map from {sa}"),
                (f"{sa}.self_symmetry.ply", a, ca[maps["self_a"]], f"{sa} coloured through its self-symmetry"),
                (f"{sb}.ply", b, cb, f"{sb} coloured by position"),
                (f"{sb}.self_symmetry.ply", b, cb[maps["self_b"]], f"{sb} coloured through its self-symmetry")):
            path = os.path.join(out_dir, fname)
            write_ply(path, mesh.vertices, mesh.faces, colors, comment=f"dfmjax colour transfer: {what}")
            written["ply"].append(path)
    return written


def main(argv) -> None:
    """The command (absl ``main``; flags from :func:`define_flags`)."""
    from absl import flags

    from dfmjax import cli, preflight

    FLAGS = flags.FLAGS
    cli.start(argv)
    # 1. flags and the output folder, before reading anything
    preflight.check_required(FLAGS, "checkpoint", "source", "target")
    preflight.check_int("--k_refine", FLAGS.k_refine, 0, why="0 turns refinement off")
    preflight.check_int("--refine_samples", FLAGS.refine_samples, 0, why="0 iterates on every vertex")
    preflight.check_int("--refine_step", FLAGS.refine_step, 1)
    preflight.check_int("--up_axis", FLAGS.up_axis, 0, 2, why="0 = x, 1 = y, 2 = z")
    preflight.check_float("--feature_weight", FLAGS.feature_weight, 0, why="0 is the paper's ZoomOut")
    if FLAGS.self_feature_weight is not None:
        preflight.check_float("--self_feature_weight", FLAGS.self_feature_weight, 0, why="0 is the paper's ZoomOut")
    pair_consensus = preflight.check_pair_consensus("--pair_consensus", FLAGS.pair_consensus)
    preflight.check_output_dir(FLAGS.out_dir, "--out_dir")
    # 2. the meshes, then the checkpoint against its config, then the meshes against the model
    from dfmjax.mesh import load_mesh

    a, b = load_mesh(FLAGS.source), load_mesh(FLAGS.target)
    checkpoint = resolve_checkpoint(FLAGS.checkpoint)
    cfg = preflight.checkpoint_config(checkpoint)  # the config alone: the size checks first
    k = cfg.model.k
    preflight.check_refinement(FLAGS.k_refine, k, FLAGS.refine_step, "--refine_step")
    need, reason = preflight.basis_need(cfg.model, FLAGS.k_refine)
    preflight.check_vertex_counts([(FLAGS.source, a.n_vertices), (FLAGS.target, b.n_vertices)], need, reason,
                                  hint="use a finer mesh" + (" or a smaller --k_refine" if FLAGS.k_refine else ""))
    cfg, params, _ = preflight.check_checkpoint(checkpoint)
    sa, sb = output_stems(a, b)
    if FLAGS.k_refine and not FLAGS.refine_samples:
        na, nb = a.n_vertices, b.n_vertices
        slow = preflight.slow_zoomout_warning([(na, nb), (nb, na), (na, nb), (nb, na), (na, na), (nb, nb)], k,
                                              FLAGS.k_refine, FLAGS.refine_step,
                                              f"{sa} ({na:,} vertices) and {sb} ({nb:,} vertices)")
        if slow:
            print(f"warning: {slow} (--refine_samples 2000 --refine_step 5 iterates on samples, 5 eigenfunctions "
                  "a step, instead)", file=sys.stderr, flush=True)
    if sa != a.name:
        print(f"note: source and target are both named {a.name!r}: writing {sa}.* and {sb}.*", file=sys.stderr)
    # 3. the work
    from dfmjax.inference import Matcher
    from dfmjax.refine import RefineConfig

    matcher = Matcher(cfg.model, params, k_refine=FLAGS.k_refine,
                      refinement=RefineConfig(n_samples=FLAGS.refine_samples, step=FLAGS.refine_step,
                                              feature_weight=FLAGS.feature_weight,
                                              self_feature_weight=FLAGS.self_feature_weight,
                                              involutive_self=FLAGS.involutive_self, pair_consensus=pair_consensus))
    r = matcher.match(a, b)
    out = write_outputs(a, b, r, FLAGS.out_dir, (sa, sb), up_axis=FLAGS.up_axis, ply=FLAGS.ply)
    extra = f" and {len(out['ply'])} coloured PLY meshes" if out["ply"] else ""
    print(f"wrote point maps to {FLAGS.out_dir}/, {out['png'][0]}{extra}")


def run() -> None:
    """Entry point of the installed ``dfmjax-match`` command."""
    from dfmjax import cli

    define_flags()
    cli.run(main)
