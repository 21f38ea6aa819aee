r"""Match two meshes with a trained model: point maps as text and a colour-transfer PNG.

Usage:
  python experiments/match.py --checkpoint benchmarks/checkpoints/faust \
      --source a.off --target b.off --out_dir matches/

Writes ``<a>__<b>.direct.txt`` and ``<a>__<b>.symmetric.txt`` (for every
vertex of a, a 0-based vertex of b; ZoomOut-refined, unrefined under raw/),
``<a>.self_symmetry.txt`` and ``<b>.self_symmetry.txt``, and
``<a>__<b>.png``: b coloured by position, a coloured through the direct and the
symmetric map, and each shape coloured through its own symmetry.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import flags

from dfmjax import cli

FLAGS = flags.FLAGS
flags.DEFINE_string("checkpoint", None, "Training workdir or its checkpoints/<step> folder. Required.")
flags.DEFINE_string("source", None, "Source mesh a (.off/.ply/.obj). Required.")
flags.DEFINE_string("target", None, "Target mesh b. Required.")
flags.DEFINE_string("out_dir", "matches", "Output folder.")
flags.DEFINE_integer("k_refine", 100, "ZoomOut's final basis size (0: no refinement).")
flags.DEFINE_integer("up_axis", 1, "Vertical axis of the meshes, for the figure (FAUST_r: 1 = y).")


def main(argv):
    from dfmjax.errors import DfmError
    from dfmjax.evaluation import save_point_map
    from dfmjax.inference import Matcher
    from dfmjax.mesh import load_mesh
    from dfmjax.viz import plot_color_transfer, vertex_colors

    cli.start(argv)
    for f in ("checkpoint", "source", "target"):
        if not getattr(FLAGS, f):
            raise DfmError(f"--{f} is required")
    a, b = load_mesh(FLAGS.source), load_mesh(FLAGS.target)
    matcher = Matcher.from_checkpoint(FLAGS.checkpoint, k_refine=FLAGS.k_refine)
    r = matcher.match(a, b)
    maps = r.refined if r.refined else r.raw
    os.makedirs(os.path.join(FLAGS.out_dir, "raw"), exist_ok=True)
    for stage, d in (("raw", r.raw), ("refined", r.refined)):
        if not d:
            continue
        folder = os.path.join(FLAGS.out_dir, "raw") if stage == "raw" else FLAGS.out_dir
        save_point_map(os.path.join(folder, f"{a.name}__{b.name}.direct.txt"), d["direct_ab"])
        save_point_map(os.path.join(folder, f"{a.name}__{b.name}.symmetric.txt"), d["symmetric_ab"])
        save_point_map(os.path.join(folder, f"{a.name}.self_symmetry.txt"), d["self_a"])
        save_point_map(os.path.join(folder, f"{b.name}.self_symmetry.txt"), d["self_b"])
    cb, ca = vertex_colors(b.vertices), vertex_colors(a.vertices)
    png = os.path.join(FLAGS.out_dir, f"{a.name}__{b.name}.png")
    plot_color_transfer(png, [
        (b, cb, f"{b.name} (target)"),
        (a, cb[maps["direct_ab"]], f"{a.name}: direct"),
        (a, cb[maps["symmetric_ab"]], f"{a.name}: symmetric"),
        (a, ca[maps["self_a"]], f"{a.name}: self-symmetry"),
        (b, cb[maps["self_b"]], f"{b.name}: self-symmetry"),
    ], up_axis=FLAGS.up_axis)
    print(f"wrote point maps to {FLAGS.out_dir}/ and {png}")


if __name__ == "__main__":
    cli.run(main)
