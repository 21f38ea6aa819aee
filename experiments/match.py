r"""Match two meshes with a trained model: point maps as text, a colour-transfer PNG and coloured PLY meshes.

Usage:
  python experiments/match.py --checkpoint benchmarks/checkpoints/faust \
      --source a.off --target b.off --out_dir matches/

The same command is installed as ``dfmjax-match``; ``--checkpoint`` defaults to the shipped model
``faust`` (dfmjax/pretrained/). Outputs, the checks made before any work and the flags:
dfmjax/cli_match.py. Writes ``<a>__<b>.direct.txt`` and ``<a>__<b>.symmetric.txt`` (for every
vertex of a, a 0-based vertex of b; ZoomOut-refined, unrefined under raw/),
``<a>.self_symmetry.txt`` and ``<b>.self_symmetry.txt``, ``<a>__<b>.png``, and the colour transfer
as PLY meshes (``<a>.ply``, ``<a>__<b>.direct.ply``, ``<a>__<b>.symmetric.ply``,
``<a>.self_symmetry.ply``, ``<b>.ply``, ``<b>.self_symmetry.ply``). When both files have the same
name (``x/a.off`` and ``y/a.off``), the stems are ``a.source`` and ``a.target``.

Every input (flags, the output folder, both meshes, the checkpoint and its fit to
its config, the meshes' vertex counts against the basis sizes) is checked before
any work, so bad input is one ``error:`` line, exit status 2, and nothing written.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from dfmjax import cli, cli_match
from dfmjax.cli_match import main  # the command's logic lives in the library

cli_match.define_flags()

if __name__ == "__main__":
    cli.run(main)
