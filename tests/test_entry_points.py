"""The installed commands (issue 37): ``dfmjax-train``, ``dfmjax-adapt``, ``dfmjax-eval`` beside
``dfmjax-match``, the top-level API, the shipped configs, scoring saved maps against one's own
ground truth, and training on a folder of meshes and nothing else.

The commands run as subprocesses started the way the installed entry points start them (the
function named in pyproject.toml, with ``sys.argv[0]`` the command's name), so the tests need no
reinstall. Everything runs on generated tiny shapes (under 700 vertices) and a tiny network; the
one training run that succeeds takes 3 steps.
"""

import dataclasses
import glob
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pytest

import dfmjax
from dfmjax import synthetic
from dfmjax.cli import load_config_file
from dfmjax.cli_train import held_back_note
from dfmjax.configs import available
from dfmjax.datasets import ShapeDataset
from dfmjax.errors import DfmError
from dfmjax.evaluation import save_point_map
from dfmjax.geodesic import GeodesicDistances
from dfmjax.metrics import map_error
from dfmjax.model import ModelConfig

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
with open(os.path.join(REPO, "pyproject.toml"), "rb") as _f:
    SCRIPTS = tomllib.load(_f)["project"]["scripts"]

# the network of tests/test_unsupervised.py's runs: DiffusionNet on WKS, mirror-tied branches
TINY = ModelConfig(
    backbone="diffusionnet",
    backbone_cfg=(("preset", "cpu"), ("input", "wks"), ("width", 24), ("n_blocks", 2), ("out_dim", 32), ("k_eig", 48)),
    k=20, branches="mirror",
)


def _entry(name, *args, cache=None, timeout=300):
    """Run installed command ``name`` as its console script does; ``(rc, stdout, stderr)``."""
    module, func = SCRIPTS[name].split(":")
    code = f"import sys; sys.argv[0] = {name!r}; from {module} import {func}; {func}()"
    env = dict(os.environ, PYTHONUNBUFFERED="1", JAX_PLATFORMS="cpu", PYTHONPATH=REPO)
    if cache is not None:
        env["DFMJAX_CACHE"] = str(cache)
    p = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, env=env,
                       timeout=timeout, cwd=REPO)
    return p.returncode, p.stdout, p.stderr


def _error_line(rc, err, *words):
    assert rc == 2, err[-3000:]
    assert "Traceback" not in err, err
    line = [ln for ln in err.strip().splitlines() if ln.strip()][-1]
    assert line.startswith("error:"), line
    for w in words:
        assert w in line, line
    return line


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    """A generated family (train 000-003, test 004) with ground truth, and the same five meshes
    alone in a folder (no split file, no corres/): a user's unlabelled collection."""
    base = tmp_path_factory.mktemp("entry")
    root = synthetic.write_family(str(base / "fam"), n_train=4, n_test=1, seed=3, n_subdiv=1)
    mine = base / "mine"
    mine.mkdir()
    for f in glob.glob(os.path.join(root, "shapes", "*.off")):
        shutil.copy(f, mine)
    return ShapeDataset(root), str(mine), base


def _tiny_config(path, diverge=False):
    """A config file: the shipped ``unsupervised`` recipe with the tiny network (and, to make a run
    fail on its second step, a learning rate that overflows the weights)."""
    over = ", lr=1e30, lr_end=1e29" if diverge else ""
    path.write_text(
        "import dataclasses\nfrom dfmjax.cli import load_config_file\nfrom dfmjax.model import ModelConfig\n\n"
        "def get_config():\n"
        "    return dataclasses.replace(load_config_file('unsupervised'), "
        f"model=ModelConfig.from_json({TINY.to_json()!r}), batch_pairs=2, n_val_pairs=2{over})\n")
    return str(path)


# ---------------------------------------------------------------------------- the package's face
def test_entry_points_are_declared_and_each_help_lists_its_own_flags():
    assert set(SCRIPTS) >= {"dfmjax-match", "dfmjax-train", "dfmjax-adapt", "dfmjax-eval"}
    own = {"dfmjax-match": ["--source", "--out_dir", "--checkpoint", "--refinement"],  # its shared refinement flags too
           "dfmjax-train": ["--workdir", "--config", "--batch_pairs", "--val_every"],
           "dfmjax-adapt": ["--checkpoint", "--out", "--lr"],
           "dfmjax-eval": ["--map", "--gt_source", "--gt_target", "--kind"]}
    for name, words in own.items():
        rc, out, err = _entry(name, "--help")
        text = out + err
        assert "flags:" in text and "Traceback" not in text, text[-2000:]
        for w in words:
            assert re.search(rf"^\s+{re.escape(w)}\b", text, re.M) or f"--[no]{w[2:]}" in text, (name, w, text[:3000])
        assert name in text.split("flags:")[0] or "dfmjax" in text.split("flags:")[0]  # its own usage text


def test_top_level_api_is_lazy_and_complete():
    p = subprocess.run([sys.executable, "-c", "import sys, dfmjax; print('jax' in sys.modules); "
                        "print(sorted(n for n in dir(dfmjax) if not n.startswith('_')))"],
                       capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=REPO), timeout=120)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[0] == "False"  # importing the package does not start JAX
    for name in ("Matcher", "load_mesh", "RefineConfig", "evaluate_maps"):
        assert name in lines[1]
    from dfmjax.inference import Matcher
    from dfmjax.refine import RefineConfig

    assert dfmjax.Matcher is Matcher and dfmjax.RefineConfig is RefineConfig and callable(dfmjax.load_mesh)
    with pytest.raises(AttributeError):
        dfmjax.no_such_name


def test_shipped_configs_resolve_by_name_and_equal_the_experiments_files():
    need = {"faust_wks", "faust_wks_point", "faust_wks_point_10k", "faust_wks_point_10k_all", "faust_unsup",
            "faust_unsup_mirror", "unsupervised", "faust_cpu"}
    assert need <= set(available())
    for name in need:
        assert load_config_file(name) == load_config_file(os.path.join(REPO, "experiments", "configs", f"{name}.py"))
    assert load_config_file("faust_wks_point:3.0").point_weight == 3.0
    own = load_config_file("unsupervised")
    mirror = load_config_file("faust_unsup_mirror")
    assert own.loss == "unsupervised" and own.model.branches == "mirror" and own.data_root == ""
    assert dataclasses.replace(own, data_root=mirror.data_root, n_val_pairs=mirror.n_val_pairs) == mirror
    with pytest.raises(DfmError, match="no such config file, nor a shipped config.*unsupervised"):
        load_config_file("no_such_config")


# ---------------------------------------------------------------------------- scoring saved maps
def test_evaluate_maps_scores_saved_maps_against_vts_files(family, tmp_path):
    ds, _, _ = family
    a, b = "synth_000", "synth_001"
    ma, mb = ds.mesh_path(a), ds.mesh_path(b)
    vts_a, vts_b = (os.path.join(ds.corres_dir, f"{n}.vts") for n in (a, b))
    direct, sym = ds.gt_p2p(a, b, "direct"), ds.gt_p2p(a, b, "symmetric")
    save_point_map(str(tmp_path / "direct.txt"), direct)
    save_point_map(str(tmp_path / "symmetric.txt"), sym)
    # the ground truth's own maps score 0 (the generated landmarks are exact and distinct)
    assert dfmjax.evaluate_maps(ma, mb, str(tmp_path / "direct.txt"), vts_a, vts_b) == pytest.approx(0.0, abs=1e-6)
    assert dfmjax.evaluate_maps(ma, mb, str(tmp_path / "symmetric.txt"), vts_a, vts_b,
                                kind="symmetric") == pytest.approx(0.0, abs=1e-6)
    # a map scored against the other kind's ground truth: what the evaluation protocol gives
    geo = GeodesicDistances(ds.mesh(b))
    wrong = dfmjax.evaluate_maps(ds.mesh(a), ds.mesh(b), direct, vts_a, vts_b, kind="symmetric")
    assert wrong > 5 and wrong == pytest.approx(map_error(direct, ds.ground_truth(a, b, "symmetric"), geo))
    # the same from 0-based arrays, and .sym.vts given directly
    assert dfmjax.evaluate_maps(ma, mb, direct, ds.landmarks(a), ds.sym_landmarks(b)) == pytest.approx(wrong)
    assert dfmjax.evaluate_maps(ma, mb, direct, vts_a, os.path.join(ds.corres_dir, f"{b}.sym.vts"),
                                kind="symmetric") == pytest.approx(wrong)
    with pytest.raises(DfmError, match="expected .* entries|has .* entries"):
        dfmjax.evaluate_maps(ma, mb, direct[:-1], vts_a, vts_b)
    # the command: files, then the dataset root's own corres/ (same figure), then bad input
    out = tmp_path / "res.json"
    rc, stdout, err = _entry("dfmjax-eval", "--source", ma, "--target", mb, "--map", tmp_path / "direct.txt",
                             "--gt_source", vts_a, "--gt_target", vts_b, "--kind", "symmetric", "--out", out)
    assert rc == 0, err[-2000:]
    assert float(re.search(r"symmetric error x100: ([\d.]+)", stdout).group(1)) == pytest.approx(wrong, abs=1e-3)
    assert json.loads(out.read_text())["error_x100"] == pytest.approx(wrong)
    rc, stdout, err = _entry("dfmjax-eval", "--data_root", ds.root, "--source", a, "--target", b,
                             "--map", tmp_path / "direct.txt", "--kind", "symmetric")
    assert rc == 0 and float(re.search(r"error x100: ([\d.]+)", stdout).group(1)) == pytest.approx(wrong, abs=1e-3)
    (tmp_path / "short.txt").write_text("0\n1\n")
    rc, _, err = _entry("dfmjax-eval", "--source", ma, "--target", mb, "--map", tmp_path / "short.txt",
                        "--gt_source", vts_a, "--gt_target", vts_b)
    _error_line(rc, err, "short.txt", "entries")
    rc, _, err = _entry("dfmjax-eval", "--source", ma, "--target", mb, "--map", tmp_path / "direct.txt")
    _error_line(rc, err, "--gt_source")


# ---------------------------------------------------------------------------- your own meshes
def test_a_folder_of_meshes_alone_trains_unsupervised_and_validates_label_free(family, tmp_path):
    ds, mine, _ = family
    own = ShapeDataset(mine)
    assert own.split("train") == own.names and len(own.names) == 5  # no split file: every shape trains
    assert own.split("val") == ["synth_004"] and len(own.split("fit")) == 4  # one held back
    cfg = dataclasses.replace(load_config_file("unsupervised"), data_root=mine)
    assert "not validated" in held_back_note(own, cfg, False, 0) and "synth_004" in held_back_note(own, cfg, False, 0)
    wd = tmp_path / "runs" / "mine"
    rc, out, err = _entry("dfmjax-train", "--config", _tiny_config(tmp_path / "tiny.py"), "--data_root", mine,
                          "--workdir", wd, "--steps", 3, "--val_every", 2, "--log_every", 1, "--ckpt_every", 1,
                          "--keep_checkpoints", 3, timeout=600)
    assert rc == 0, err[-3000:]
    assert "held back for validation" in err and "label-free loss" in err and "synth_004" in err, err[-3000:]
    history = [json.loads(ln) for ln in open(wd / "history.jsonl")]
    vals = {r["step"]: r["val"]["label_free_loss"] for r in history if "val" in r}
    assert sorted(vals) == [2, 3] and all(np.isfinite(list(vals.values()))), history
    assert sorted(os.listdir(wd / "checkpoints")) == ["1", "2", "3"]  # --keep_checkpoints 3
    best = min(vals, key=lambda s: (vals[s], s))  # the step chosen by the label-free loss, printed
    assert f"best validated step on disk: {best} (label_free_loss" in out, out
    assert json.loads((wd / "config.json").read_text())["loss"] == "unsupervised"


# ---------------------------------------------------------------------------- faults in training
def test_train_refuses_an_unusable_workdir_before_any_preprocessing(family, tmp_path):
    _, mine, _ = family
    (tmp_path / "afile").write_text("x")
    cache = tmp_path / "cache"  # must not appear: the error comes before any pre-processing
    for workdir, why in ((tmp_path / "afile", "not a directory"), (tmp_path / "afile" / "run", "is a file")):
        rc, _, err = _entry("dfmjax-train", "--config", "unsupervised", "--data_root", mine, "--workdir", workdir,
                            cache=cache)
        _error_line(rc, err, "--workdir", why)
    rc, _, err = _entry("dfmjax-train", "--config", "unsupervised", "--data_root", mine, cache=cache)
    _error_line(rc, err, "--workdir")
    assert not cache.exists()


def test_train_refuses_a_batch_beyond_memory_before_any_work(family, tmp_path):
    _, mine, _ = family
    cache, wd = tmp_path / "cache", tmp_path / "wd"
    rc, _, err = _entry("dfmjax-train", "--config", "unsupervised", "--data_root", mine, "--workdir", wd,
                        "--batch_pairs", 10**8, cache=cache)
    _error_line(rc, err, "--batch_pairs", "GiB", "memory")
    assert not wd.exists() and not cache.exists()


def test_train_failing_before_its_first_checkpoint_leaves_no_half_made_workdir(family, tmp_path):
    """A run that diverges on step 2 (before any checkpoint): a workdir it created is removed; in
    a folder that existed, only the run's own files go."""
    _, mine, _ = family
    cfg = _tiny_config(tmp_path / "diverge.py", diverge=True)
    wd = tmp_path / "new"
    rc, _, err = _entry("dfmjax-train", "--config", cfg, "--data_root", mine, "--workdir", wd, "--steps", 3,
                        "--val_every", 0, timeout=600)
    _error_line(rc, err, "diverged")
    assert not wd.exists()
    mine_dir = tmp_path / "existing"
    mine_dir.mkdir()
    (mine_dir / "notes.txt").write_text("the user's")
    rc, _, err = _entry("dfmjax-train", "--config", cfg, "--data_root", mine, "--workdir", mine_dir, "--steps", 3,
                        "--val_every", 0, timeout=600)
    _error_line(rc, err, "diverged")
    assert sorted(os.listdir(mine_dir)) == ["notes.txt"]
