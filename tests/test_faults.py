"""Fault injection (issue 17): bad input is one line, exit 2, nothing written, before any work;
faults during work are loud; kills and concurrent writers lose nothing.

Everything runs on generated tiny shapes (714 vertices) and a 2-step checkpoint of a tiny
network, so the suite takes a couple of minutes on 2 cores. The command-line cases run as
subprocesses, two at a time, each with an empty cache folder of its own: that folder must not
appear, which shows that the error came before any pre-processing (eigenbases, operators).
"""

import concurrent.futures
import glob
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
import zlib

import jax
import numpy as np
import pytest

from dfmjax import synthetic
from dfmjax.checkpoint import FILE_LIST, write_file_list
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, load_mesh, save_off
from dfmjax.model import ModelConfig
from dfmjax.train import TrainConfig, load_params, train

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = ModelConfig(
    backbone="diffusionnet",
    backbone_cfg=(("preset", "cpu"), ("width", 16), ("n_blocks", 1), ("out_dim", 16), ("k_eig", 32)),
    k=12,
)
# (k = 12, k_eig = 32: the matcher needs max(12, 32, --k_refine) eigenpairs, so one vertex each)


def _env(cache_dir, **extra):
    env = dict(os.environ, PYTHONUNBUFFERED="1", JAX_PLATFORMS="cpu", DFMJAX_CACHE=str(cache_dir))
    env.pop("DFMJAX_FAULT_KILL_AFTER_RECORDS", None)
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _cmd(script, *args):
    return [sys.executable, os.path.join(REPO, "experiments", script), *map(str, args)]


def _run(script, *args, cache_dir, timeout=300, **env):
    t0 = time.time()
    p = subprocess.run(_cmd(script, *args), capture_output=True, text=True, env=_env(cache_dir, **env), timeout=timeout)
    return p.returncode, p.stdout, p.stderr, time.time() - t0


# XLA's notice on loading an executable from the persistent compilation cache. The suite shares
# one such cache with its subprocesses (conftest.py), and on a loaded machine more compilations
# pass its minimum compile time and get cached, so a case that compiles something before its
# check may print this line; a user's run has no such cache unless they set one up.
_XLA_CACHE_NOTICE = "PjRt-IFRT does not track XLA executable versions"


def _one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip() and _XLA_CACHE_NOTICE not in ln]
    assert "Traceback" not in err, err
    assert len(lines) == 1, err
    assert lines[0].startswith("error: "), lines[0]
    return lines[0]


# ---------------------------------------------------------------------------------------------
# the world: a family, a checkpoint, and broken copies of both
# ---------------------------------------------------------------------------------------------
def _tetra_pair_glued():
    """Two tetrahedra sharing one vertex (and nothing else): a non-manifold vertex."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return Mesh(np.concatenate([v, -v[1:]]), np.concatenate([f, np.where(f == 0, 0, f + 3)]), "glued")


def _torus(nu, nv):
    u = np.linspace(0, 2 * np.pi, nu, endpoint=False)
    w = np.linspace(0, 2 * np.pi, nv, endpoint=False)
    U, V = np.meshgrid(u, w, indexing="ij")
    P = np.stack([(1 + 0.35 * np.cos(V)) * np.cos(U), 0.35 * np.sin(V), (1 + 0.35 * np.cos(V)) * np.sin(U)], -1)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = i * nv + j, ((i + 1) % nu) * nv + j
    c, d = ((i + 1) % nu) * nv + (j + 1) % nv, i * nv + (j + 1) % nv
    F = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([a, d, c], -1).reshape(-1, 3)])
    return Mesh(P.reshape(-1, 3), F, "torus")


def _icosphere(subdivisions):
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    return Mesh(np.asarray(ico.vertices), np.asarray(ico.faces), "ico")


def _icosphere_dataset(root, n_sub=1):
    """Two valid 42-vertex spheres in the layout (every vertex a landmark)."""
    m = _icosphere(n_sub)
    shapes = os.path.join(root, "shapes")
    os.makedirs(os.path.join(shapes, "corres"))
    for i, name in enumerate(("a", "b")):
        save_off(os.path.join(shapes, f"{name}.off"), m.replace(vertices=m.vertices * (1 + 0.1 * i)))
        idx = "\n".join(map(str, range(1, m.n_vertices + 1))) + "\n"
        for suffix in (".vts", ".sym.vts"):
            with open(os.path.join(shapes, "corres", name + suffix), "w") as f:
                f.write(idx)
    with open(os.path.join(root, "test.txt"), "w") as f:
        f.write("a\nb\n")
    return root


def _rewrite_params(src, dst, fn):
    """A copy of workdir ``src`` whose checkpoint parameters are ``fn(params)`` (orbax, as saved)."""
    import jax
    import orbax.checkpoint as ocp

    os.makedirs(os.path.join(dst, "checkpoints"))
    shutil.copy(os.path.join(src, "config.json"), dst)
    with ocp.CheckpointManager(os.path.join(src, "checkpoints")) as m:
        step = m.latest_step()
        tree = m.restore(step, args=ocp.args.StandardRestore())
    tree["params"] = jax.tree_util.tree_map(lambda x: fn(np.asarray(x)), tree["params"])
    opts = ocp.CheckpointManagerOptions(create=True, enable_async_checkpointing=False)
    with ocp.CheckpointManager(os.path.join(dst, "checkpoints"), options=opts) as m:
        m.save(step, args=ocp.args.StandardSave(tree), force=True)
        m.wait_until_finished()
    write_file_list(os.path.join(dst, "checkpoints", str(step)))  # as save_checkpoint does
    return dst


def _png_bytes(width=4, height=4):
    """A small valid PNG image (grey), built by hand: the binary file renamed ``.off`` of the tests."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    rows = b"".join(b"\0" + bytes(range(0, 4 * width, 4))[:width] for _ in range(height))
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0))
            + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b""))


def _flip_largest_array_byte(step_dir):
    """Change one byte in the middle of the largest array file of a checkpoint step (size kept)."""
    p = max(glob.glob(os.path.join(step_dir, "default", "**", "d", "*"), recursive=True), key=os.path.getsize)
    data = bytearray(open(p, "rb").read())
    data[len(data) // 2] ^= 0xFF
    open(p, "wb").write(bytes(data))
    return p


class World:
    pass


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from dfmjax import cache

    w = World()
    base = str(tmp_path_factory.mktemp("faults"))
    w.base = base
    w.cache = cache.cache_dir()  # the session's private cache, shared with the subprocesses that do work
    w.fam = synthetic.write_family(os.path.join(base, "fam"), n_train=2, n_test=3, seed=1, n_subdiv=1)
    shapes = os.path.join(w.fam, "shapes")
    w.a, w.b = os.path.join(shapes, "synth_002.off"), os.path.join(shapes, "synth_003.off")
    w.cfg = TrainConfig(model=TINY, data_root=w.fam, steps=2, batch_pairs=2, n_val_pairs=0)
    w.run = os.path.join(base, "run")
    train(w.cfg, w.run, ckpt_every=1, progress=False, log=lambda s: None)
    step_dir = os.path.join("checkpoints", "2")

    # checkpoints that must be refused
    def copy(name):
        d = os.path.join(base, name)
        shutil.copytree(w.run, d)
        return d

    w.ck_mismatch = copy("ck_mismatch")  # parameters of width 16, config says 24
    with open(os.path.join(w.ck_mismatch, "config.json")) as f:
        c = json.load(f)
    c["model"]["backbone_cfg"]["width"] = 24
    with open(os.path.join(w.ck_mismatch, "config.json"), "w") as f:
        json.dump(c, f)
    w.ck_backbone = copy("ck_backbone")  # a DiffusionNet checkpoint whose config says KPConv
    with open(os.path.join(w.ck_backbone, "config.json")) as f:
        c = json.load(f)
    c["model"]["backbone"], c["model"]["backbone_cfg"] = "kpconv", {"preset": "cpu"}
    with open(os.path.join(w.ck_backbone, "config.json"), "w") as f:
        json.dump(c, f)
    w.ck_marker = copy("ck_marker")  # commit marker cut short
    p = os.path.join(w.ck_marker, step_dir, "commit_success.txt")
    text = open(p).read()
    open(p, "w").write(text[: len(text) // 2])
    w.ck_meta = copy("ck_meta")  # commit metadata cut short
    p = os.path.join(w.ck_meta, step_dir, "_CHECKPOINT_METADATA")
    text = open(p).read()
    open(p, "w").write(text[: len(text) // 2])
    w.ck_corrupt = copy("ck_corrupt")  # every array file cut in half
    for p in glob.glob(os.path.join(w.ck_corrupt, step_dir, "default", "**", "d", "*"), recursive=True):
        data = open(p, "rb").read()
        open(p, "wb").write(data[: len(data) // 2])
    w.ck_bitflip = copy("ck_bitflip")  # one byte of the largest array file changed, size kept
    _flip_largest_array_byte(os.path.join(w.ck_bitflip, step_dir))
    w.ck_nolist = copy("ck_nolist")  # the same damage in a step without its file list
    _flip_largest_array_byte(os.path.join(w.ck_nolist, step_dir))
    os.remove(os.path.join(w.ck_nolist, step_dir, FILE_LIST))
    w.ck_nan = _rewrite_params(w.run, os.path.join(base, "ck_nan"), lambda x: x * np.nan)
    w.ck_badjson = os.path.join(base, "ck_badjson")
    os.makedirs(os.path.join(w.ck_badjson, "checkpoints"))
    open(os.path.join(w.ck_badjson, "config.json"), "w").write("{not json")

    # meshes that must be refused
    m = load_mesh(w.a)
    md = os.path.join(base, "meshes")
    os.makedirs(md)
    w.mesh = {}

    def put(name, text=None, mesh=None):
        p = os.path.join(md, name)
        if mesh is not None:
            save_off(p, mesh)
        else:
            open(p, "w").write(text)
        w.mesh[name.split(".")[0]] = p

    put("triangle.off", "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    put("ico12.off", mesh=_icosphere(0))  # 12 vertices
    put("huge.off", mesh=m.replace(vertices=m.vertices * 1e200))
    put("glued.off", mesh=_tetra_pair_glued())
    put("soup.off", mesh=Mesh(m.vertices[m.faces].reshape(-1, 3), np.arange(3 * m.n_faces).reshape(-1, 3), "soup"))
    good = open(w.a).read()
    head = good.splitlines()[1].split()
    put("fewer_faces.off", good.replace(" ".join(head), f"{head[0]} {int(head[1]) - 1} 0", 1))
    put("cut.off", good.rstrip("\n")[:-2])
    tet = "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n"
    put("empty.off", "")
    put("garbage.off", "this is not a mesh\n1 2\n")
    put("nan.off", tet.replace("0 1 0", "nan 1 0") + "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    put("range.off", tet + "3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 9\n")
    put("degen.off", "OFF\n5 5 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n2 0 0\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n3 0 1 4\n")
    put("iso.off", "OFF\n5 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n5 5 5\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n")
    put("nm_edge.off", "OFF\n5 3 0\n0 0 0\n1 0 0\n0 1 0\n0 -1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n3 0 1 4\n")
    w.mesh["missing"] = os.path.join(md, "missing.off")
    open(os.path.join(md, "image.off"), "wb").write(_png_bytes())  # a PNG renamed .off
    w.mesh["image"] = os.path.join(md, "image.off")
    w.mesh["folder"] = os.path.join(md, "a_folder.off")  # a folder where a mesh file is expected
    os.makedirs(w.mesh["folder"])

    # datasets that must be refused
    w.ds_small = _icosphere_dataset(os.path.join(base, "ds_small"))  # 42-vertex shapes
    w.ds_one = os.path.join(base, "ds_one")  # a one-shape training split
    shutil.copytree(w.fam, w.ds_one)
    open(os.path.join(w.ds_one, "train.txt"), "w").write("synth_000\n")
    w.ds_badvts = os.path.join(base, "ds_badvts")
    shutil.copytree(w.fam, w.ds_badvts)
    vts = os.path.join(w.ds_badvts, "shapes", "corres", "synth_003.vts")
    lines = open(vts).read().splitlines()
    open(vts, "w").write("\n".join(["99999"] + lines[1:]) + "\n")
    w.ds_noshape = os.path.join(base, "ds_noshape")
    shutil.copytree(w.fam, w.ds_noshape)
    os.remove(os.path.join(w.ds_noshape, "shapes", "synth_004.off"))
    w.a_file = w.a  # an existing file where a folder is expected
    return w


# ---------------------------------------------------------------------------------------------
# bad input: one line, exit 2, nothing written, before any work
# ---------------------------------------------------------------------------------------------
def _match(w, src, tgt, *extra, ck=None, out="OUT"):
    return ("match.py", ["--checkpoint", ck or w.run, "--source", src, "--target", tgt, "--out_dir", out, *extra])


def _eval(w, *extra, ck=None, root=None, out="OUT/res.json"):
    return ("evaluate.py", ["--checkpoint", ck or w.run, "--data_root", root or w.fam, "--out", out, *extra])


def _train(w, *extra):
    return ("train.py", ["--config", os.path.join(REPO, "experiments", "configs", "synthetic.py"),
                         "--data_root", w.fam, "--workdir", "OUT/run", *extra])


def _gen(w, *extra):
    return ("generalisation.py", ["--records", "OUT/records", "--out", "OUT/table", *extra])


def _prep(w, *extra, root=None):
    return ("prepare.py", ["--data_root", root or w.fam, *extra])


# id -> (command builder, words the one line must hold); "OUT" is replaced by a fresh folder of
# the case (whose output must not appear)
CASES = {
    # -- the table ------------------------------------------------------------------
    "mesh_3_vertices": (lambda w: _match(w, w.mesh["triangle"], w.b), ["triangle.off", "3 vertices", "at least 100"]),
    "mesh_12_vertices_no_refine": (lambda w: _match(w, w.mesh["ico12"], w.b, "--k_refine", "0"),
                                   ["ico12.off", "12 vertices", "at least 32", "k_eig=32"]),
    "out_dir_unwritable": (lambda w: _match(w, w.a, w.b, out="/proc/dfmjax-out"), ["--out_dir", "not writable"]),
    "out_dir_is_a_file": (lambda w: _match(w, w.a, w.b, out=w.a_file), ["--out_dir", "not a directory"]),
    "out_unwritable": (lambda w: _eval(w, out="/proc/dfmjax/res.json"), ["--out", "not writable"]),
    "out_is_a_folder": (lambda w: _eval(w, out=w.base), ["--out", "is a directory"]),
    "out_parent_is_a_file": (lambda w: _eval(w, out=os.path.join(w.a_file, "res.json")), ["--out", "is a file"]),
    "save_maps_is_a_file": (lambda w: _eval(w, "--save_maps", w.a_file), ["--save_maps", "not a directory"]),
    "save_maps_unwritable": (lambda w: _eval(w, "--save_maps", "/proc/dfmjax-maps"), ["--save_maps", "not writable"]),
    "ckpt_other_width": (lambda w: _match(w, w.a, w.b, ck=w.ck_mismatch),
                         ["does not fit its config", "(16, 16) in the checkpoint, (24, 24) for the config"]),
    "ckpt_other_backbone": (lambda w: _eval(w, ck=w.ck_backbone), ["does not fit its config", "kpconv"]),
    "ckpt_marker_cut": (lambda w: _match(w, w.a, w.b, ck=w.ck_marker), ["commit_success.txt", "cut short"]),
    "ckpt_metadata_cut": (lambda w: _eval(w, ck=w.ck_meta), ["_CHECKPOINT_METADATA", "not committed"]),
    "ckpt_missing_step": (lambda w: _match(w, w.a, w.b, ck=os.path.join(w.run, "checkpoints", "99")),
                          ["no step 99", "steps 1, 2"]),
    "ckpt_corrupt": (lambda w: _eval(w, ck=w.ck_corrupt), ["corrupt checkpoint", "ck_corrupt"]),
    "ckpt_one_byte_damaged": (lambda w: _match(w, w.a, w.b, ck=w.ck_bitflip),
                              ["corrupt checkpoint", "ck_bitflip", "damaged"]),
    "ckpt_no_file_list_one_byte_damaged": (lambda w: _match(w, w.a, w.b, ck=w.ck_nolist),
                                           ["unverifiable checkpoint", "ck_nolist", "no dfmjax_files.json",
                                            "write_file_list"]),
    "mesh_is_a_folder": (lambda w: _match(w, w.mesh["folder"], w.b), ["a_folder.off", "is a folder, not a mesh file"]),
    "mesh_binary_renamed_off": (lambda w: _match(w, w.a, w.mesh["image"]),
                                ["image.off", "not a text OFF file", "binary content", "PNG"]),
    "train_batch_pairs_0": (lambda w: _train(w, "--batch_pairs", "0"), ["batch_pairs", "0", ">= 1"]),
    "train_batch_pairs_negative": (lambda w: _train(w, "--batch_pairs", "-1"), ["batch_pairs", "-1", ">= 1"]),
    "train_steps_negative": (lambda w: _train(w, "--steps", "-5"), ["steps", "-5", ">= 1"]),
    "train_steps_0": (lambda w: _train(w, "--steps", "0"), ["steps", "0", ">= 1"]),
    "ckpt_nan_weights": (lambda w: _match(w, w.a, w.b, ck=w.ck_nan), ["NaN/inf weights"]),
    "coordinates_1e200": (lambda w: _match(w, w.mesh["huge"], w.b), ["huge.off", "magnitude", "rescale"]),
    "non_manifold_vertex": (lambda w: _match(w, w.a, w.mesh["glued"]), ["glued.off", "non-manifold vertices"]),
    "triangle_soup": (lambda w: _match(w, w.mesh["soup"], w.b), ["soup.off", "triangle soup", "merge"]),
    "off_header_fewer_faces": (lambda w: _match(w, w.mesh["fewer_faces"], w.b),
                               ["fewer_faces.off", "more lines follow the faces"]),
    "off_cut_in_last_face": (lambda w: _match(w, w.mesh["cut"], w.b), ["cut.off", "cut short"]),
    "empty_split": (lambda w: _eval(w, "--pairs", "train", root=w.ds_one), ["no pairs", "--pairs", "1 shape"]),
    "max_pairs_negative": (lambda w: _eval(w, "--max_pairs", "-1"), ["--max_pairs", "-1"]),
    "n_landmarks_negative": (lambda w: _eval(w, "--n_landmarks", "-1"), ["--n_landmarks", "-1"]),
    "consensus_maps_missing": (lambda w: ("consensus_ablation.py", ["--maps", os.path.join(w.base, "no_maps"),
                                                                    "--data_root", w.fam, "--split", "train",
                                                                    "--out", "OUT/c.json"]),
                               ["--maps", "no_maps", "does not exist"]),
    "consensus_point_map_missing": (lambda w: ("consensus_ablation.py", ["--maps", os.path.join(w.fam, "shapes"),
                                                                         "--data_root", w.fam, "--split", "train",
                                                                         "--out", "OUT/c.json"]),
                                    [".direct.txt", "point-map file is missing"]),
    "k_refine_negative": (lambda w: _eval(w, "--k_refine", "-5"), ["--k_refine", "-5"]),
    "k_refine_not_above_k": (lambda w: _match(w, w.a, w.b, "--k_refine", "10"), ["--k_refine", "must exceed 12"]),
    "refine_step_0": (lambda w: _eval(w, "--refine_step", "0"), ["--refine_step", "0"]),
    "eval_feature_weight_nan": (lambda w: _eval(w, "--feature_weight", "nan"), ["--feature_weight", "not a number"]),
    "eval_pair_consensus_unknown": (lambda w: _eval(w, "--pair_consensus", "mirror"), ["--pair_consensus", "'mirror'"]),
    "match_feature_weight_negative": (lambda w: _match(w, w.a, w.b, "--feature_weight", "-0.5"),
                                      ["--feature_weight", "-0.5", ">= 0"]),
    "refine_step_0": (lambda w: _match(w, w.a, w.b, "--refine_step", "0"), ["--refine_step", "0"]),
    "refine_step_above_range": (lambda w: _match(w, w.a, w.b, "--k_refine", "20", "--refine_step", "9"),
                                ["--refine_step", "9", "8 eigenfunctions"]),
    "up_axis_9": (lambda w: _match(w, w.a, w.b, "--up_axis", "9"), ["--up_axis", "9"]),
    "prepare_k_negative": (lambda w: _prep(w, "--k", "-3"), ["--k", "-3"]),
    "prepare_k_above_vertices": (lambda w: _prep(w, "--k", "1000"), ["synth_000.off", "at least 1000"]),
    "prepare_workers_0": (lambda w: _prep(w, "--workers", "0"), ["--workers"]),
    "prepare_perturb_level_7": (lambda w: _prep(w, "--perturb_out", "OUT", "--perturb_levels", "7"),
                                ["--perturb_levels", "1..5"]),
    "prepare_perturb_kind_unknown": (lambda w: _prep(w, "--perturb_out", "OUT", "--perturb_kinds", "bogus"),
                                     ["--perturb_kinds", "bogus"]),
    "eval_mesh_too_small": (lambda w: _eval(w, root=w.ds_small), ["a.off", "42 vertices", "at least 100"]),
    "flag_not_an_integer": (lambda w: _match(w, w.a, w.b, "--k_refine", "abc"), ["--k_refine", "abc"]),
    "flag_unknown": (lambda w: _eval(w, "--no_such_flag", "1"), ["no_such_flag"]),
    "align_to_missing": (lambda w: _gen(w, "--align_to", os.path.join(w.base, "nope.off")), ["nope.off", "--align_to"]),
    "align_to_nan_mesh": (lambda w: _gen(w, "--align_to", w.mesh["nan"]), ["nan.off", "NaN"]),
    "feature_weight_negative": (lambda w: _gen(w, "--feature_weight", "-1"), ["--feature_weight", "-1", ">= 0"]),
    "gen_guided_with_feature_weight": (lambda w: _gen(w, "--refinement", "guided", "--feature_weight", "0.5"),
                                       ["--refinement", "--feature_weight"]),
    "align_rounds_not_numbers": (lambda w: _gen(w, "--align_to", w.a, "--align_rounds", "abc"), ["--align_rounds", "abc"]),
    "align_ablation_variant_unknown": (lambda w: ("align_ablation.py", ["--variants", "bogus", "--out", "OUT/a"]),
                                       ["--variants", "bogus"]),
    # -- cases handled before the issue (kept as they were) ------------------------------
    "mesh_empty": (lambda w: _match(w, w.mesh["empty"], w.b), ["empty.off", "empty"]),
    "mesh_garbage": (lambda w: _match(w, w.mesh["garbage"], w.b), ["garbage.off", "cannot be read"]),
    "mesh_nan": (lambda w: _match(w, w.mesh["nan"], w.b), ["nan.off", "NaN"]),
    "mesh_index_range": (lambda w: _match(w, w.mesh["range"], w.b), ["range.off", "out of range"]),
    "mesh_degenerate": (lambda w: _match(w, w.mesh["degen"], w.b), ["degen.off", "degenerate"]),
    "mesh_isolated": (lambda w: _match(w, w.mesh["iso"], w.b), ["iso.off", "isolated"]),
    "mesh_non_manifold_edge": (lambda w: _match(w, w.mesh["nm_edge"], w.b), ["nm_edge.off", "non-manifold edges"]),
    "mesh_missing": (lambda w: _match(w, w.a, w.mesh["missing"]), ["missing.off", "no such mesh file"]),
    "ckpt_missing": (lambda w: _eval(w, ck=os.path.join(w.base, "nope")), ["nope", "not found"]),
    "ckpt_config_unreadable": (lambda w: _match(w, w.a, w.b, ck=w.ck_badjson), ["config.json"]),
    "dataset_missing": (lambda w: _eval(w, root=os.path.join(w.base, "no_data")), ["no_data", "does not exist"]),
    "dataset_vts_out_of_range": (lambda w: _eval(w, root=w.ds_badvts), ["synth_003.vts", "out of range"]),
    "dataset_split_names_missing_mesh": (lambda w: _eval(w, root=w.ds_noshape), ["synth_004"]),
    "flag_enum": (lambda w: _eval(w, "--geodesics", "fast"), ["--geodesics", "exact"]),
    "flag_required": (lambda w: ("evaluate.py", ["--data_root", w.fam, "--out", "OUT/x.json"]), ["--checkpoint"]),
}
# cases whose check comes before JAX starts (flags and output locations): well under a second
EARLY = {"align_ablation_variant_unknown", "consensus_maps_missing", "eval_feature_weight_nan",
         "eval_pair_consensus_unknown", "gen_guided_with_feature_weight", "flag_enum", "flag_not_an_integer",
         "flag_required", "flag_unknown", "k_refine_negative", "match_feature_weight_negative",
         "max_pairs_negative", "n_landmarks_negative", "out_dir_is_a_file", "out_dir_unwritable", "out_is_a_folder",
         "out_parent_is_a_file", "out_unwritable", "prepare_k_negative", "prepare_perturb_kind_unknown",
         "prepare_perturb_level_7", "prepare_workers_0", "refine_step_0", "save_maps_is_a_file",
         "save_maps_unwritable", "up_axis_9", "refine_step_0"}


@pytest.fixture(scope="module")
def bad_runs(world, tmp_path_factory, request):
    """Run every selected case (three at a time; ``-k`` runs only the chosen ones); returns
    id -> (rc, stderr, seconds, out folder, cache folder)."""
    base = tmp_path_factory.mktemp("cases")
    chosen = {item.callspec.params["case"] for item in request.session.items
              if getattr(item, "originalname", "") == "test_bad_input_is_one_line_exit_2_nothing_written"}

    def one(name):
        out = os.path.join(base, name, "out")
        cache = os.path.join(base, name, "cache")
        script, args = CASES[name][0](world)
        args = [a.replace("OUT", out) if isinstance(a, str) else a for a in args]
        rc, _, err, dt = _run(script, *args, cache_dir=cache, timeout=120)
        return name, (rc, err, dt, out, cache)

    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        res = dict(pool.map(one, sorted(chosen) or CASES))
    print({k: round(v[2], 1) for k, v in res.items()}, "TOTAL", sum(v[2] for v in res.values()))
    return res


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input_is_one_line_exit_2_nothing_written(bad_runs, case):
    rc, err, dt, out, cache = bad_runs[case]
    line = _one_error_line(err)
    assert rc == 2, (rc, err)
    for word in CASES[case][1]:
        assert word in line, (word, line)
    assert not os.path.exists(out), os.listdir(os.path.dirname(out))  # nothing written
    assert not os.path.exists(cache), "the error came after pre-processing had started"
    # start-up (interpreter, absl, numpy: ~0.6 s; JAX + orbax: ~4 s more on this 2-core machine)
    # included, two cases at a time on a loaded machine
    assert dt < (10 if case in EARLY else 40), dt


def test_unwritable_folder_also_refused_by_permissions(tmp_path):
    """A read-only folder is refused as a normal user; root may write there, and the check (a
    probe file created and removed, as root ignores permission bits) then lets it pass."""
    from dfmjax import preflight

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        target = str(ro / "sub" / "res.json")
        if os.access(str(ro), os.W_OK):  # root
            preflight.check_output_file(target, "--out")
        else:
            with pytest.raises(DfmError, match=r"not writable \(--out\)"):
                preflight.check_output_file(target, "--out")
        assert os.listdir(ro) == []
    finally:
        ro.chmod(0o700)


def test_checkpoint_file_list_written_and_required(world, tmp_path):
    """Every saved step records its files. A step without the record (an older checkpoint, or a kill
    between orbax's commit and the record) is refused, naming the fix, since a damaged array file in
    it would load unnoticed; once the record is written (write_file_list) it loads as before. Training
    resumes from such a step with a warning (restore_checkpoint)."""
    from dfmjax import checkpoint as ck

    step_dir = os.path.join(world.run, "checkpoints", "2")
    listed = json.load(open(os.path.join(step_dir, ck.FILE_LIST)))["files"]
    on_disk = {os.path.relpath(os.path.join(r, n), step_dir) for r, _, ns in os.walk(step_dir) for n in ns}
    assert set(listed) == on_disk - {ck.FILE_LIST} and len(listed) > 3
    assert ck.check_file_list(step_dir) is True
    legacy = str(tmp_path / "legacy")
    shutil.copytree(world.run, legacy)
    for s in ck.committed_steps(os.path.join(legacy, "checkpoints")):
        os.remove(os.path.join(legacy, "checkpoints", str(s), ck.FILE_LIST))
    legacy_step = os.path.join(legacy, "checkpoints", "2")
    assert ck.check_file_list(legacy_step, required=False) is False
    with pytest.raises(ck.CheckpointError, match=r"unverifiable checkpoint \(.*legacy/checkpoints/2\): no "
                       r"dfmjax_files\.json.*write_file_list"):
        ck.load_params(legacy)
    mngr = ck.manager(legacy)
    tree = ck.restore_on_local_device(mngr, 2)
    with pytest.warns(UserWarning, match="no dfmjax_files.json .* resuming from this step"):
        ck.restore_checkpoint(mngr, 2, tree["params"], tree["opt_state"])
    ck.write_file_list(legacy_step)  # the fix the message names
    _, params, step = ck.load_params(legacy)
    _, params_ref, _ = ck.load_params(world.run)
    assert step == 2
    for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(params_ref)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _shipped_steps():
    """Every checkpoint step shipped in the package or committed under benchmarks/checkpoints."""
    pattern = ("dfmjax/pretrained/*/checkpoints/*", "benchmarks/checkpoints/*/checkpoints/*")
    return sorted(p for pat in pattern for p in glob.glob(os.path.join(REPO, pat)) if os.path.basename(p).isdigit())


def test_shipped_checkpoints_have_their_file_lists():
    """Shipped and committed checkpoints load under the required file list: each step has one and
    every file matches it (hashing only: no JAX)."""
    from dfmjax.checkpoint import check_file_list

    steps = _shipped_steps()
    assert len(steps) >= 4, steps
    for step_dir in steps:
        assert check_file_list(step_dir) is True, step_dir


def test_one_flipped_byte_of_a_small_checkpoint_is_found(tmp_path):
    """A copy of a small shipped checkpoint with one byte of an array file changed (size kept) is
    refused, naming the file, with its file list; without the list it is refused as unverifiable
    (it used to load silently, exit 0)."""
    from dfmjax.checkpoint import CheckpointError, check_file_list

    src = os.path.join(REPO, "dfmjax", "pretrained", "faust_xyz")
    wd = str(tmp_path / "faust_xyz")
    shutil.copytree(src, wd)
    (step_dir,) = glob.glob(os.path.join(wd, "checkpoints", "*"))
    assert check_file_list(step_dir) is True
    damaged = _flip_largest_array_byte(step_dir)
    with pytest.raises(CheckpointError, match=r"corrupt checkpoint \(" + re.escape(damaged) + r"\): its content "
                       r"differs from what was written \(damaged\)"):
        check_file_list(step_dir)
    os.remove(os.path.join(step_dir, FILE_LIST))
    with pytest.raises(CheckpointError, match=r"unverifiable checkpoint \(" + re.escape(step_dir) + r"\): no "
                       r"dfmjax_files\.json"):
        check_file_list(step_dir)


def test_mesh_too_small_for_the_basis_is_one_error_in_the_api(tmp_path):
    """A 3-vertex mesh loads (it is a valid triangle), but the Python API's match used to fail with a
    bare ``ValueError: basis has 3 eigenpairs, 100 requested``: now one DfmError names the mesh, its
    vertex count, the eigenpairs needed and the fix (the command line refuses it in its preflight:
    case mesh_3_vertices). Raised before the network runs (no compilation)."""
    from dfmjax.inference import Matcher
    from dfmjax.spectral import laplacian_basis

    p = str(tmp_path / "triangle.off")
    open(p, "w").write("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    tri = load_mesh(p)
    with pytest.raises(DfmError, match=r"mesh too small for the requested basis \(mesh 'triangle'\): 3 vertices, "
                       r"100 eigenpairs needed \(the model's k=12, the backbone's k_eig=32, k_refine=100\).*"
                       r"use a finer mesh \(at least 100 vertices; the model itself needs 32 eigenpairs\)"):
        Matcher(TINY, params=None, k_refine=100).match(tri, tri)
    ico = _icosphere(1)  # 42 vertices: enough for the model's 32, not for ZoomOut's 100
    with pytest.raises(DfmError, match=r"\(mesh 'ico'\): 42 vertices, 100 eigenpairs needed.*a smaller k_refine "
                       r"\(at most 42; 0: no ZoomOut refinement\)"):
        Matcher(TINY, params=None, k_refine=100).prepare(ico)
    with pytest.raises(DfmError, match=r"\(mesh 'triangle'\): 3 vertices, 5 eigenpairs needed.*finer mesh"):
        laplacian_basis(tri, 5)
    assert laplacian_basis(tri, 3).k == 3  # as many eigenpairs as vertices is fine


def test_folder_or_binary_file_given_as_a_mesh(tmp_path):
    """A folder is reported as a folder (not 'no such mesh file'), a PNG renamed .off as binary
    content (not a raw utf-8 decoding error); a stray Latin-1 byte in a comment still loads."""
    folder = tmp_path / "shapes.off"
    folder.mkdir()
    with pytest.raises(DfmError, match=re.escape(f"{folder}: is a folder, not a mesh file")):
        load_mesh(str(folder))
    png = tmp_path / "image.off"
    png.write_bytes(_png_bytes())
    with pytest.raises(DfmError, match=re.escape(f"{png}: not a text OFF file (binary content: a PNG image)")):
        load_mesh(str(png))
    noise = tmp_path / "noise.off"
    noise.write_bytes(np.random.default_rng(0).integers(128, 256, 3000, dtype=np.uint8).tobytes())
    with pytest.raises(DfmError, match=re.escape(f"{noise}: not a text OFF file (binary content)")):
        load_mesh(str(noise))
    latin = tmp_path / "latin.off"
    latin.write_bytes("OFF\n# caf\xe9\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n".encode("latin-1"))
    assert load_mesh(str(latin)).n_vertices == 3


def test_check_is_fast_in_process(world):
    """The checks of a checkpoint and two meshes take well under 2 s once the libraries are imported."""
    from dfmjax import preflight

    preflight.check_checkpoint(world.run)  # imports, compile-free warm-up
    t0 = time.time()
    cfg, _, _ = preflight.check_checkpoint(world.run)
    a, b = load_mesh(world.a), load_mesh(world.b)
    need, why = preflight.basis_need(cfg.model, 100)
    preflight.check_vertex_counts([(world.a, a.n_vertices), (world.b, b.n_vertices)], need, why)
    preflight.check_output_dir(os.path.join(world.base, "new_out"), "--out_dir")
    assert time.time() - t0 < 2.0
    assert not os.path.exists(os.path.join(world.base, "new_out"))


# ---------------------------------------------------------------------------------------------
# faults during work
# ---------------------------------------------------------------------------------------------
def test_nan_maps_are_an_error_naming_the_pair(world):
    """NaN weights make NaN maps: they must not become point maps (API; on the command line NaN
    weights are refused before any work, case ckpt_nan_weights). Collapsed (all-zero) features
    no longer give NaN: the solve's relative ridge keeps them finite (test_fmaps)."""
    import jax

    from dfmjax.datasets import ShapeDataset
    from dfmjax.evaluation import evaluate
    from dfmjax.inference import Matcher

    cfg, params, _ = load_params(world.run)
    nan = jax.tree_util.tree_map(lambda x: x * np.nan, params)
    matcher = Matcher(cfg.model, nan, k_refine=0)
    a, b = load_mesh(world.a), load_mesh(world.b)
    with pytest.raises(DfmError, match=r"non-finite functional maps \(pair synth_002 -> synth_003\)"):
        matcher.match(a, b, refine=False)
    ds = ShapeDataset(world.fam)
    records = os.path.join(world.base, "nan_records")
    with pytest.raises(DfmError, match="non-finite functional maps"):
        evaluate(matcher, ds, ds.pairs("test")[:2], refine=False, progress=False, records_dir=records)
    assert not glob.glob(os.path.join(records, "*.npz"))


def test_evaluate_sigkill_then_rerun_resumes(world, tmp_path):
    """SIGKILL mid-run (right after the 4th of 9 per-pair records): the rerun scores only the
    other 5, and the JSON and maps equal an uninterrupted evaluation's."""
    from dfmjax.datasets import ShapeDataset
    from dfmjax.evaluation import evaluate
    from dfmjax.inference import Matcher

    out, maps = str(tmp_path / "res.json"), str(tmp_path / "maps")
    args = _eval(world, "--k_refine", "20", "--save_maps", maps, "--noprogress", out=out)
    rc, _, err, _ = _run(args[0], *args[1], cache_dir=world.cache, DFMJAX_FAULT_KILL_AFTER_RECORDS=4)
    assert rc == -signal.SIGKILL, (rc, err)
    records = out + ".partial"
    assert len(glob.glob(os.path.join(records, "*.npz"))) == 4
    assert not os.path.exists(out)
    rc, _, err, _ = _run(*args[:1], *[a for a in args[1] if a != "--noprogress"], cache_dir=world.cache)
    assert rc == 0, err
    assert "Traceback" not in err
    assert "resuming: 4 of 9" in err, err
    assert not os.path.exists(records)  # removed once the outputs are written
    with open(out) as f:
        res = json.load(f)
    assert len(glob.glob(os.path.join(maps, "*.txt"))) == 6 * 2 + 3
    assert len(glob.glob(os.path.join(maps, "raw", "*.txt"))) == 6 * 2 + 3

    cfg, params, _ = load_params(world.run)
    ds = ShapeDataset(world.fam)
    ref = evaluate(Matcher(cfg.model, params, k_refine=20), ds, ds.pairs("test"), progress=False)
    for stage in ("raw", "zoomout"):
        for key in ("per_pair", "per_shape"):
            got, want = res[stage][key], ref[stage][key]
            assert [r.get("source", r.get("shape")) for r in got] == [r.get("source", r.get("shape")) for r in want]
            for g, r in zip(got, want):
                for kind in ("direct", "symmetric", "self_symmetry"):
                    if kind in r:
                        assert abs(g[kind] - r[kind]) < 1e-9, (stage, g, r)


def test_records_of_other_settings_or_cut_short_are_not_reused(tmp_path):
    from dfmjax.records import PairRecords

    rec = {"raw": {"direct": (np.array([0.1, 0.2]), np.array([3, 4]))}}
    PairRecords(str(tmp_path), "settings-1").save("a", "b", rec)
    got = PairRecords(str(tmp_path), "settings-1").load("a", "b")
    np.testing.assert_array_equal(got["raw"]["direct"][0], [0.1, 0.2])
    np.testing.assert_array_equal(got["raw"]["direct"][1], [3, 4])
    assert PairRecords(str(tmp_path), "settings-2").load("a", "b") is None  # other flags/weights
    assert PairRecords(str(tmp_path), "settings-1").load("b", "a") is None
    (p,) = glob.glob(str(tmp_path / "*.npz"))
    data = open(p, "rb").read()
    open(p, "wb").write(data[: len(data) // 2])
    assert PairRecords(str(tmp_path), "settings-1").load("a", "b") is None  # recomputed, not loaded


def test_failed_json_write_removes_what_the_run_wrote(tmp_path):
    """The JSON is written last; when it fails, the point maps and curves of the run go too."""
    from dfmjax.evaluation import write_results

    maps = tmp_path / "maps"
    maps.mkdir()
    written = []
    for i in range(3):
        (maps / f"m{i}.txt").write_text("0\n")
        written.append(str(maps / f"m{i}.txt"))
    out = tmp_path / "res.json"
    out.mkdir()  # the JSON cannot be written where a folder is
    lm = {"raw": {"direct": np.array([0.1, 0.3]), "symmetric": np.array([0.2]), "self_symmetry": np.zeros(0)}}
    with pytest.raises(OSError):
        write_results({"_landmark_errors": lm, "n_pairs": 1}, str(out), "t", written)
    assert sorted(os.listdir(tmp_path)) == ["maps", "res.json"] and not os.listdir(maps)
    assert not os.listdir(out)


def test_atomic_writes_keep_the_umask_mode(tmp_path):
    from dfmjax.cache import atomic_save_npz, atomic_write_text

    old = os.umask(0o027)
    try:
        atomic_write_text(str(tmp_path / "a.txt"), "x")
        atomic_save_npz(str(tmp_path / "b.npz"), x=np.zeros(2))
    finally:
        os.umask(old)
    for name in ("a.txt", "b.npz"):
        assert (os.stat(tmp_path / name).st_mode & 0o777) == 0o640, name
    os.umask(0o002)
    try:
        atomic_write_text(str(tmp_path / "c.txt"), "x")
    finally:
        os.umask(old)
    assert (os.stat(tmp_path / "c.txt").st_mode & 0o777) == 0o664
    assert not [f for f in os.listdir(tmp_path) if f.startswith(".tmp-")]


def _cut(path):
    data = open(path, "rb").read()
    open(path, "wb").write(data[: len(data) // 2])


def test_cache_entries_cut_short_are_recomputed(world, fresh_cache):
    """A geodesic entry (local matrix, full rows) or an eigenbasis cut by hand is detected,
    recomputed and replaced, never loaded (it used to be a BadZipFile traceback on every rerun)."""
    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.mesh import normalize_area
    from dfmjax.spectral import laplacian_basis

    mesh = load_mesh(world.b)
    src = np.arange(0, mesh.n_vertices - 3, 7)
    dst = src + 3
    d0 = GeodesicDistances(mesh).pairwise(src, dst)
    rows0 = GeodesicDistances(mesh).rows(np.array([0, 5]))
    (local,) = glob.glob(os.path.join(fresh_cache, "geodesic", "*", "local.npz"))
    rows = glob.glob(os.path.join(fresh_cache, "geodesic", "*", "rows-*.npz"))
    assert rows
    for p in [local] + rows:
        _cut(p)
    np.testing.assert_array_equal(GeodesicDistances(mesh).pairwise(src, dst), d0)
    np.testing.assert_array_equal(GeodesicDistances(mesh).rows(np.array([0, 5])), rows0)
    for p in [local] + rows:  # replaced by complete entries
        with np.load(p) as z:
            [z[k] for k in z.files]
    scaled = normalize_area(mesh, center=False)
    e0 = laplacian_basis(scaled, 20).evals
    (basis,) = glob.glob(os.path.join(fresh_cache, "basis", "*.npz"))
    _cut(basis)
    # recomputed, not loaded: equal up to the eigensolver's round-off (threaded BLAS sums in any order)
    np.testing.assert_allclose(laplacian_basis(scaled, 20).evals, e0, rtol=1e-9, atol=1e-10)
    with np.load(basis) as z:
        [z[k] for k in z.files]


def test_two_prepare_processes_on_one_cache(world, tmp_path):
    """Two prepare.py runs on one empty cache at once: both succeed, no entry is broken, no
    temporary file is left, and a reader polling meanwhile never sees a partial file."""
    from dfmjax.cache import file_mode

    cache = str(tmp_path / "shared-cache")
    args = _prep(world, "--k", "40", "--geodesics", "test")[1]
    procs = [subprocess.Popen(_cmd("prepare.py", *args), env=_env(cache), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for _ in range(2)]
    seen, broken, stop = set(), [], threading.Event()

    def reader():
        while not stop.is_set():
            for p in glob.glob(os.path.join(cache, "**", "*.npz"), recursive=True):
                try:
                    with np.load(p) as z:
                        [z[k] for k in z.files]
                    seen.add(p)
                except FileNotFoundError:
                    pass
                except Exception as e:  # a partial or corrupt file
                    broken.append((p, repr(e)))
            time.sleep(0.05)

    t = threading.Thread(target=reader)
    t.start()
    try:
        outs = [p.communicate(timeout=300) for p in procs]
    finally:
        stop.set()
        t.join()
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err
        assert "Traceback" not in err
    assert not broken, broken
    entries = glob.glob(os.path.join(cache, "**", "*.npz"), recursive=True)
    assert len(entries) >= 5 + 3 and seen  # 5 bases, 3 local geodesic matrices
    for p in entries:
        with np.load(p) as z:
            [z[k] for k in z.files]
        assert (os.stat(p).st_mode & 0o777) == file_mode(), p  # not mkstemp's 0600
    leftovers = [f for _, _, fs in os.walk(cache) for f in fs if f.startswith(".tmp-")]
    assert not leftovers, leftovers


def test_same_file_name_in_two_folders(world, tmp_path):
    """x/s.off -> y/s.off: both self-symmetry maps are kept (s.source.*, s.target.*)."""
    (tmp_path / "x").mkdir()
    (tmp_path / "y").mkdir()
    shutil.copy(world.a, tmp_path / "x" / "s.off")
    shutil.copy(world.b, tmp_path / "y" / "s.off")
    out = tmp_path / "out"
    script, args = _match(world, str(tmp_path / "x" / "s.off"), str(tmp_path / "y" / "s.off"), "--k_refine", "20",
                          out=str(out))
    rc, _, err, _ = _run(script, *args, cache_dir=world.cache)
    assert rc == 0, err
    assert "Traceback" not in err
    a = np.loadtxt(out / "s.source.self_symmetry.txt", dtype=int)
    b = np.loadtxt(out / "s.target.self_symmetry.txt", dtype=int)
    assert a.shape == (load_mesh(world.a).n_vertices,) and b.shape == (load_mesh(world.b).n_vertices,)
    assert (out / "s.source__s.target.direct.txt").is_file()
    assert (out / "raw" / "s.source.self_symmetry.txt").is_file()
    from dfmjax.cache import file_mode

    assert (os.stat(out / "s.source.self_symmetry.txt").st_mode & 0o777) == file_mode()


def test_zoomout_estimate_matches_the_measured_rate():
    """The estimate reproduces the benchmark it is calibrated on (1.72 s for a 5k pair, 30 -> 100)
    and grows with the product of the vertex counts."""
    from dfmjax.preflight import slow_zoomout_warning, zoomout_seconds

    t = zoomout_seconds([(5000, 5000)], 30, 100, 1)
    assert 1.5 < t < 1.9, t
    assert zoomout_seconds([(5000, 200_000)], 30, 100, 1) > 35 * t
    assert zoomout_seconds([(5000, 5000)], 30, 30, 1) == 0
    assert slow_zoomout_warning([(5000, 5000)] * 6, 30, 100, 1, "x") is None
    msg = slow_zoomout_warning([(200_000, 200_000)], 30, 100, 1, "x")
    # ZoomOut's cost grows with n_a * n_b: 1600 x the 5k pair's, i.e. tens of minutes
    assert zoomout_seconds([(200_000, 200_000)], 30, 100, 1) > 1000 * t
    assert "about" in msg and (" min " in msg or " h " in msg) and "--k_refine 0" in msg, msg


def test_200k_vertex_target_warns_with_an_estimate(world, tmp_path):
    """A 200,000-vertex target: the estimate line (time and memory, matched through proxies) comes
    within seconds, before the work (the run is stopped once it has appeared)."""
    big = str(tmp_path / "big.off")
    save_off(big, _torus(500, 400))
    p = subprocess.Popen(_cmd("match.py", "--checkpoint", world.run, "--source", world.a, "--target", big,
                              "--out_dir", str(tmp_path / "out")),
                         env=_env(world.cache), stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                         start_new_session=True)
    t0, lines = time.time(), []
    try:
        for line in p.stderr:
            lines.append(line)
            if line.startswith("estimate:"):
                break
        dt = time.time() - t0
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
    warning = [ln for ln in lines if ln.startswith("estimate:")]
    assert warning, "".join(lines)
    assert "200,000 vertices" in warning[0] and "about" in warning[0] and "proxies" in warning[0]
    assert " s " in warning[0] or " min " in warning[0] or " h " in warning[0]
    assert "Traceback" not in "".join(lines)
    assert dt < 60, dt
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------------------------
# training: SIGKILL mid-step and mid-checkpoint-write, then resume; NaN on any step
# ---------------------------------------------------------------------------------------------
def _tiny_config_file(w, path, steps):
    path.write_text(
        "from dfmjax.model import ModelConfig\nfrom dfmjax.train import TrainConfig\n\n"
        "def get_config():\n"
        f"    return TrainConfig(model=ModelConfig.from_json({TINY.to_json()!r}), data_root={w.fam!r}, "
        f"steps={steps}, batch_pairs=2, n_val_pairs=0)\n")
    return str(path)


def test_train_sigkill_mid_step_and_mid_checkpoint_then_resume_is_bitwise_exact(world, tmp_path):
    import jax

    steps = 6
    cfg_file = _tiny_config_file(world, tmp_path / "tiny.py", steps)
    # one persistent compilation cache for the four processes: only the first compiles
    jit_env = dict(JAX_COMPILATION_CACHE_DIR=str(tmp_path / "jit"), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")

    def train_run(wd, kill=None):
        env = dict(jit_env, **({"DFMJAX_FAULT_KILL": kill} if kill else {}))
        p = subprocess.run(_cmd("train.py", "--config", cfg_file, "--workdir", wd, "--ckpt_every", 1,
                                "--log_every", 1, "--val_every", 0),
                           capture_output=True, text=True, env=_env(world.cache, **env), timeout=300)
        return p.returncode, p.stderr

    ref, hurt = str(tmp_path / "ref"), str(tmp_path / "hurt")
    rc, err = train_run(ref)
    assert rc == 0, err[-2000:]
    rc, err = train_run(hurt, kill="step:3")  # after step 3's update, before its checkpoint
    assert rc == -signal.SIGKILL, err[-2000:]
    from dfmjax.checkpoint import committed_steps

    assert committed_steps(os.path.join(hurt, "checkpoints"))[-1] == 2
    rc, err = train_run(hurt, kill="ckpt:5")  # while orbax writes step 5's checkpoint
    assert rc == -signal.SIGKILL, err[-2000:]
    assert committed_steps(os.path.join(hurt, "checkpoints"))[-1] in (4, 5)
    rc, err = train_run(hurt)
    assert rc == 0 and "Traceback" not in err, err[-2000:]
    _, p_ref, s_ref = load_params(ref)
    _, p_hurt, s_hurt = load_params(hurt)
    assert s_ref == s_hurt == steps
    for x, y in zip(jax.tree_util.tree_leaves(p_ref), jax.tree_util.tree_leaves(p_hurt)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with open(os.path.join(hurt, "history.jsonl")) as f:
        logged = [json.loads(line)["step"] for line in f if '"loss"' in line]
    assert logged == list(range(1, steps + 1)), logged  # every step once: nothing lost, nothing twice


def test_nan_on_a_training_step_is_an_error_naming_the_step(world, tmp_path):
    from dfmjax.batching import build_bank
    from dfmjax.datasets import ShapeDataset
    from dfmjax.train import TrainingDiverged

    ds = ShapeDataset(world.fam)
    bank = build_bank(ds, ds.split("train"), world.cfg.model, progress=False)
    bad = dict(bank.records)
    bad["xyz"] = bank.records["xyz"].copy()
    bad["xyz"][:, 0] = np.nan  # a NaN coordinate on every shape: step 1's loss is NaN
    import dataclasses

    bank = dataclasses.replace(bank, records=bad)
    wd = str(tmp_path / "nan")
    with pytest.raises(TrainingDiverged, match=r"step 1\b.*not applied"):
        train(world.cfg, wd, ckpt_every=1, bank=bank, progress=False, log=lambda s: None)
    from dfmjax.checkpoint import committed_steps

    assert committed_steps(os.path.join(wd, "checkpoints")) == []  # no checkpoint of a diverged step
