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

from dfmjax import cli, cli_refine, match_run, preflight, pretrained
from dfmjax.cache import atomic_write_text
from dfmjax.evaluation import save_point_map
from dfmjax.inference import Matcher
from dfmjax.proxy import figure_mesh
from dfmjax.viz import plot_color_transfer, vertex_colors, write_ply

__all__ = ["define_flags", "resolve_checkpoint", "output_stems", "write_outputs", "main", "run"]


def define_flags() -> None:
    """Define the command's absl flags (once; called by :func:`run` and ``experiments/match.py``)."""
    from absl import flags

    if "source" in flags.FLAGS:
        return
    flags.DEFINE_string("checkpoint", "faust", "Training workdir, its checkpoints/<step> folder, or a shipped "
                        "model's name (dfmjax.pretrained; default: faust).")
    flags.DEFINE_string("source", None, "Source mesh a (.off/.ply/.obj), or a point cloud (.ply without faces, "
                        ".xyz, .npy: dfmjax.point_cloud). Required.")
    flags.DEFINE_string("target", None, "Target mesh b. Required.")
    flags.DEFINE_string("out_dir", "matches", "Output folder.")
    cli_refine.define_flags()  # --refinement, --candidates and the per-option flags, shared with every script
    match_run.define_flags()  # --proxy, --proxy_above, --proxy_vertices, --quiet
    flags.DEFINE_integer("up_axis", 1, "Vertical axis of the meshes, for the figure (0 = x, 1 = y, 2 = z; FAUST_r: 1).")
    flags.DEFINE_bool("ply", True, "Also write the colour transfer as coloured PLY meshes.")


def resolve_checkpoint(value: str) -> str:
    """A ``--checkpoint`` value as a folder: a shipped model's name as its package folder, a path as
    is, once :func:`dfmjax.pretrained.resolve_checkpoint` (the one resolver) has checked it: a value
    that is neither is one error line naming ``--checkpoint``."""
    workdir, _, _ = pretrained.resolve_checkpoint(value)
    return workdir if pretrained.shipped_name(value) else value


def confidence_lines(result, sa: str, sb: str, candidates) -> List[str]:
    """One line per refined map with its label-free confidence and the candidate kept, and a
    ``warning:`` line for each map whose confidence is below ``candidates.warn_below``."""
    if not result.confidence:
        return []
    what = {"direct_ab": f"direct {sa} -> {sb}", "direct_ba": f"direct {sb} -> {sa}",
            "symmetric_ab": f"symmetric {sa} -> {sb}", "symmetric_ba": f"symmetric {sb} -> {sa}",
            "self_a": f"self-symmetry of {sa}", "self_b": f"self-symmetry of {sb}"}
    lines = ["confidence (label-free, 0-1): " + ", ".join(
        f"{what[n]} {c:.2f} ({result.chosen[n]})" for n, c in result.confidence.items())]
    for n, c in result.confidence.items():
        if c < candidates.warn_below:
            lines.append(f"warning: the {what[n]} map looks failed (confidence {c:.2f} < {candidates.warn_below}; "
                         "label-free energy: its functional map is far from commuting with the Laplacians); check it "
                         "before use")
    return lines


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
    sa, sb = stems or output_stems(a, b)
    written = {"maps": [], "png": [], "ply": []}
    maps = result.refined if result.refined else result.raw
    for stage, d in (("raw", result.raw), ("refined", result.refined)):
        if not d:
            continue
        folder = os.path.join(out_dir, "raw") if stage == "raw" else out_dir
        os.makedirs(folder, exist_ok=True)
        for fname, key in ((f"{sa}__{sb}.direct.txt", "direct_ab"), (f"{sa}__{sb}.symmetric.txt", "symmetric_ab"),
                           (f"{sb}__{sa}.direct.txt", "direct_ba"), (f"{sb}__{sa}.symmetric.txt", "symmetric_ba"),
                           (f"{sa}.self_symmetry.txt", "self_a"), (f"{sb}.self_symmetry.txt", "self_b")):
            save_point_map(os.path.join(folder, fname), d[key])
            written["maps"].append(os.path.join(folder, fname))
    readme = os.path.join(out_dir, "README.txt")
    conf = "".join(f"  {n}: {c:.3f} (from the {result.chosen[n]} candidate)\n" for n, c in result.confidence.items())
    atomic_write_text(readme, (
        f"dfmjax point maps between {sa} (a) and {sb} (b). A file <x>__<y>.<kind>.txt maps x -> y: line i holds\n"
        f"the 0-based vertex of y that vertex i of x goes to. direct: left to left; symmetric: left to right;\n"
        f"<x>.self_symmetry.txt: x's own reflectional symmetry (x -> x). Refined maps here, unrefined under raw/.\n"
        f"{sa}__{sb}.png draws {sb} coloured by position and {sa} through {sa}__{sb}.direct/symmetric.txt;\n"
        f"the PLYs colour {sb} through {sb}__{sa}.direct/symmetric.txt (colours of {sa} pulled back).\n"
        + (f"Label-free confidence of each refined map (0-1; below 0.5: likely failed):\n{conf}" if conf else "")))
    written["maps"].append(readme)
    cb, ca = vertex_colors(b.vertices), vertex_colors(a.vertices)
    png = os.path.join(out_dir, f"{sa}__{sb}.png")
    fa, fb = figure_mesh(a), figure_mesh(b)  # a large mesh is drawn with its proxy's faces
    plot_color_transfer(png, [
        (fb, cb, f"{sb} (target)"),
        (fa, cb[maps["direct_ab"]], f"{sa}: direct"),
        (fa, cb[maps["symmetric_ab"]], f"{sa}: symmetric"),
        (fa, ca[maps["self_a"]], f"{sa}: self-symmetry"),
        (fb, cb[maps["self_b"]], f"{sb}: self-symmetry"),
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

    FLAGS = flags.FLAGS
    cli.start(argv)
    # 1. flags and the output folder, before reading anything
    preflight.check_required(FLAGS, "checkpoint", "source", "target")
    preflight.check_int("--up_axis", FLAGS.up_axis, 0, 2, why="0 = x, 1 = y, 2 = z")
    kw = cli_refine.checked_kwargs(FLAGS, FLAGS.checkpoint)
    rc = kw.get("refinement")
    k_refine, refine_step, refine_samples = (rc.k_end, rc.step, rc.n_samples) if rc is not None else (0, 1, 0)
    match_run.check_flags(FLAGS)  # --proxy_above, --proxy_vertices
    preflight.check_output_dir(FLAGS.out_dir, "--out_dir")
    # 2. the meshes, then the checkpoint against its config, then the meshes against the model
    from dfmjax.point_cloud import load_shape  # a mesh, or a point cloud (no faces)

    import time

    t_load = time.perf_counter()  # its stage line comes after every check (bad input is one line)
    a, b = load_shape(FLAGS.source), load_shape(FLAGS.target)
    t_load = time.perf_counter() - t_load
    checkpoint = resolve_checkpoint(FLAGS.checkpoint)
    cfg = preflight.checkpoint_config(checkpoint)  # the config alone: the size checks first
    k = cfg.model.k
    preflight.check_refinement(k_refine, k, refine_step, "--refine_step")
    need, reason = preflight.basis_need(cfg.model, k_refine)
    preflight.check_vertex_counts([(FLAGS.source, a.n_vertices), (FLAGS.target, b.n_vertices)], need, reason,
                                  hint="use a finer mesh" + (" or a smaller --k_refine" if k_refine else ""))
    cfg, params, _ = preflight.check_checkpoint(checkpoint)
    sa, sb = output_stems(a, b)
    proxy, progress = match_run.plan(FLAGS, a, b, kw, t_load)  # the estimate line; refused if it cannot fit
    if k_refine and not refine_samples and not proxy:
        na, nb = a.n_vertices, b.n_vertices
        slow = preflight.slow_zoomout_warning([(na, nb), (nb, na), (na, nb), (nb, na), (na, na), (nb, nb)], k,
                                              k_refine, refine_step,
                                              f"{sa} ({na:,} vertices) and {sb} ({nb:,} vertices)")
        if slow:
            print(f"warning: {slow} (--refine_samples 2000 --refine_step 5 iterates on samples, 5 eigenfunctions "
                  "a step, instead)", file=sys.stderr, flush=True)
    if sa != a.name:
        print(f"note: source and target are both named {a.name!r}: writing {sa}.* and {sb}.*", file=sys.stderr)
    # 3. the work
    matcher = Matcher(cfg.model, params, **kw)
    print(f"{FLAGS.checkpoint}: {cli_refine.describe(kw)}", file=sys.stderr, flush=True)
    r = match_run.run_match(matcher, a, b, proxy=proxy, progress=progress)  # stage lines, pair cache
    for line in confidence_lines(r, sa, sb, matcher.candidates):
        print(line, file=sys.stderr if line.startswith("warning") else sys.stdout, flush=True)
    with progress.stage(f"writing {FLAGS.out_dir}/"):
        out = write_outputs(a, b, r, FLAGS.out_dir, (sa, sb), up_axis=FLAGS.up_axis, ply=FLAGS.ply)
    extra = f" and {len(out['ply'])} coloured PLY meshes" if out["ply"] else ""
    print(f"wrote point maps to {FLAGS.out_dir}/, {out['png'][0]}{extra}")


def run() -> None:
    """Entry point of the installed ``dfmjax-match`` command."""
    define_flags()
    cli.run(main)
