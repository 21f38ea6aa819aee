"""Bad input through the command-line tools: non-zero exit, one clear line, no partial output."""

import os
import subprocess
import sys

import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(script, *args, cwd=None):
    env = dict(os.environ, PYTHONUNBUFFERED="1", JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, os.path.join(REPO, "experiments", script), *args], capture_output=True,
                       text=True, cwd=cwd, env=env, timeout=300)
    return p.returncode, p.stdout, p.stderr


def _assert_one_clear_line(rc, err, *words):
    assert rc != 0
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert lines, "no message"
    msg = lines[-1]
    for w in words:
        assert w in msg, msg


def _tiny_dataset(root):
    """A valid two-shape dataset in the layout (icospheres, every vertex a landmark), so that
    a command gets past the data root and reaches what a test is about."""
    import numpy as np
    import trimesh

    from dfmjax.mesh import Mesh, save_off

    shapes = root / "shapes"
    (shapes / "corres").mkdir(parents=True)
    ico = trimesh.creation.icosphere(subdivisions=1)
    for i, name in enumerate(("a", "b")):
        save_off(str(shapes / f"{name}.off"), Mesh(ico.vertices * (1 + 0.1 * i), ico.faces, name))
        idx = np.arange(1, len(ico.vertices) + 1)
        (shapes / "corres" / f"{name}.vts").write_text("\n".join(map(str, idx)) + "\n")
        (shapes / "corres" / f"{name}.sym.vts").write_text("\n".join(map(str, idx)) + "\n")
    (root / "train.txt").write_text("a\n")
    (root / "test.txt").write_text("a\nb\n")
    return root


def test_evaluate_missing_checkpoint(tmp_path):
    data = _tiny_dataset(tmp_path / "data")
    out = tmp_path / "out.json"
    rc, _, err = _run("evaluate.py", "--checkpoint", str(tmp_path / "nope"), "--data_root", str(data),
                      "--out", str(out))
    _assert_one_clear_line(rc, err, "error:", "nope")  # the checkpoint's problem, not the data root's
    assert not out.exists()


def test_match_broken_mesh_and_missing_file(tmp_path):
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\nnan 1 0\n3 0 1 2\n")
    good = tmp_path / "missing.off"
    rc, _, err = _run("match.py", "--checkpoint", str(tmp_path), "--source", str(bad), "--target", str(good),
                      "--out_dir", str(tmp_path / "m"))
    _assert_one_clear_line(rc, err, "bad.off", "NaN")
    assert not (tmp_path / "m").exists()
    bad.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    rc, _, err = _run("match.py", "--checkpoint", str(tmp_path), "--source", str(bad), "--target", str(good),
                      "--out_dir", str(tmp_path / "m"))
    _assert_one_clear_line(rc, err, "missing.off", "no such mesh file")


def test_unknown_flag_value():
    rc, _, err = _run("train.py", "--backbone", "resnet", "--workdir", "/tmp/x")
    assert rc != 0 and "Traceback" not in err
    assert "backbone" in err


def test_train_refuses_other_config_in_workdir(tmp_path):
    """A workdir holding checkpoints of another config is refused (one that never reached a
    checkpoint is taken over instead: dfmjax.train._workdir_state)."""
    wd = tmp_path / "wd"
    (wd / "checkpoints" / "5").mkdir(parents=True)
    (wd / "config.json").write_text(
        '{"model": {"backbone": "kpconv", "backbone_cfg": {}, "k": 30, "lam": 0.001}, "data_root": "x", '
        '"split": "train", "batch_pairs": 4, "steps": 5, "lr": 0.001, "lr_end": 0.0001, "seed": 0, '
        '"augment": true, "n_val_pairs": 0}'
    )
    from dfmjax import synthetic

    root = synthetic.write_family(str(tmp_path / "fam"), n_train=2, n_test=1, n_subdiv=1)
    rc, _, err = _run("train.py", "--config", os.path.join(REPO, "experiments", "configs", "synthetic.py"),
                      "--data_root", root, "--workdir", str(wd), "--val_every", "0")
    _assert_one_clear_line(rc, err, "different config")
    assert sorted(os.listdir(wd)) == ["checkpoints", "config.json"]


def test_evaluate_mismatched_checkpoint(tmp_path):
    """A checkpoint folder whose config names an unknown backbone option: one line, no output."""
    wd = tmp_path / "wd"
    (wd / "checkpoints").mkdir(parents=True)
    (wd / "config.json").write_text("{not json")
    from dfmjax import synthetic

    root = synthetic.write_family(str(tmp_path / "fam"), n_train=2, n_test=2, n_subdiv=1)
    out = tmp_path / "o.json"
    rc, _, err = _run("evaluate.py", "--checkpoint", str(wd), "--data_root", root, "--out", str(out))
    _assert_one_clear_line(rc, err, "config")
    assert not out.exists()


def test_config_argument_selects_an_ablation_and_refuses_unknown_ones():
    """``config.py:arg`` passes ``arg`` to ``get_config``: the ablation config drops exactly the
    named term (and keeps every other field of the run it ablates); an unknown term, or an
    argument to a config that takes none, is one clear error naming the file."""
    import dataclasses

    from dfmjax.cli import load_config_file
    from dfmjax.errors import DfmError
    from dfmjax.unsupervised import TERMS, UnsupervisedConfig

    cfgs = os.path.join(REPO, "experiments", "configs")
    full = load_config_file(os.path.join(cfgs, "faust_unsup_mirror.py"))
    assert load_config_file(os.path.join(cfgs, "faust_unsup_ablation.py:none")) == full
    for term in TERMS:
        cfg = load_config_file(os.path.join(cfgs, f"faust_unsup_ablation.py:{term}"))
        loss = UnsupervisedConfig.from_items(cfg.loss_cfg)
        assert [t for t in TERMS if getattr(loss, t) == 0] == [term]
        assert dataclasses.replace(cfg, loss_cfg=full.loss_cfg) == full
    with pytest.raises(DfmError, match="faust_unsup_ablation.py:nope.*unknown loss term"):
        load_config_file(os.path.join(cfgs, "faust_unsup_ablation.py:nope"))
    with pytest.raises(DfmError, match="faust_wks.py:x.*takes no argument"):
        load_config_file(os.path.join(cfgs, "faust_wks.py:x"))


def test_every_config_loads_and_derived_configs_change_only_what_they_say():
    """Each experiments/configs/*.py builds a TrainConfig; the configs derived from faust_wks.py
    differ from it only in the fields their docstrings name (steps; the split; the preset; the point loss; the functional maps' size)."""
    import dataclasses
    import glob

    from dfmjax.cli import load_config_file
    from dfmjax.train import TrainConfig

    cfgs = os.path.join(REPO, "experiments", "configs")
    loaded = {os.path.basename(p): load_config_file(p) for p in sorted(glob.glob(os.path.join(cfgs, "*.py")))}
    assert loaded and all(isinstance(c, TrainConfig) for c in loaded.values())
    base = loaded["faust_wks.py"]
    assert base.split == "fit" and base.val_split == "val"
    assert dataclasses.replace(loaded["faust_wks_10k.py"], steps=base.steps) == base
    full = loaded["faust_wks_full.py"]
    assert (full.split, full.val_split, full.n_val_pairs) == ("train", "", 0)
    assert dataclasses.replace(full, split="fit", val_split="val", n_val_pairs=base.n_val_pairs) == base
    large = loaded["faust_wks_large.py"]
    assert dict(large.model.backbone_cfg) == {**dict(base.model.backbone_cfg), "preset": "cpu_large"}
    assert dataclasses.replace(large, model=base.model) == base
    dnfull = loaded["faust_wks_dnfull.py"]
    assert dict(dnfull.model.backbone_cfg) == {**dict(base.model.backbone_cfg), "preset": "full"}
    assert dataclasses.replace(dnfull, model=base.model) == base
    kp = loaded["faust_kpconv.py"]
    assert (kp.model.backbone, dict(kp.model.backbone_cfg)) == ("kpconv", {"preset": "cpu"})
    assert dataclasses.replace(kp, model=base.model) == base
    point = loaded["faust_wks_point.py"]
    assert point.point_weight == 1.0 and dataclasses.replace(point, point_weight=0.0) == base
    point10k = loaded["faust_wks_point_10k.py"]
    assert dataclasses.replace(point10k, steps=base.steps, point_weight=0.0) == base and point10k.point_weight == 3.0
    point_all = loaded["faust_wks_point_10k_all.py"]
    assert (point_all.split, point_all.val_split, point_all.n_val_pairs) == ("train", "", 0)
    assert dataclasses.replace(point_all, split="fit", val_split="val", n_val_pairs=base.n_val_pairs) == point10k
    k50 = loaded["faust_wks_point_10k_k50.py"]
    assert k50.model.k == 50 and dataclasses.replace(k50, model=point10k.model) == point10k
    k50_all = loaded["faust_wks_point_10k_k50_all.py"]
    assert (k50_all.split, k50_all.val_split, k50_all.n_val_pairs) == ("train", "", 0)
    assert dataclasses.replace(k50_all, split="fit", val_split="val", n_val_pairs=base.n_val_pairs) == k50


def test_evaluate_symmetric_flag_lists_exactly_the_refiners_modes():
    """evaluate.py spells --symmetric's choices out (its flags load without JAX); they must be
    dfmjax.refine.SYMMETRIC_MODES, in order, or a new mode would be refused at the command line."""
    import re

    from dfmjax.refine import SYMMETRIC_MODES

    _, out, err = _run("evaluate.py", "--helpfull")  # absl exits 1 after printing the help
    m = re.search(r"--symmetric: <([^>]*)>", out + err)
    assert m, "no --symmetric enum in evaluate.py --helpfull"
    assert tuple(m.group(1).split("|")) == SYMMETRIC_MODES


def test_make_subset_links_test_labels_only_and_keeps_the_listed_test_pairs(tmp_path):
    """make_subset.py --notrain_labels: the training shapes' corres/ files are not linked (an
    unsupervised run on the subset cannot read them), the test shapes' are; the source's
    test_pairs.txt is cut to the pairs between two test shapes; a name in both splits is refused."""
    import shutil

    data = _tiny_dataset(tmp_path / "data")
    for name in ("c", "d"):
        shutil.copy(data / "shapes" / "b.off", data / "shapes" / f"{name}.off")
        for suf in (".vts", ".sym.vts"):
            shutil.copy(data / "shapes" / "corres" / f"b{suf}", data / "shapes" / "corres" / f"{name}{suf}")
    (data / "test_pairs.txt").write_text("a\tb\nb\tc\nc\td\na\td\n")
    out = tmp_path / "sub"
    rc, stdout, err = _run("make_subset.py", "--data_root", str(data), "--train", "a,b", "--test", "c,d",
                           "--notrain_labels", "--out", str(out))
    assert rc == 0, err
    assert sorted(os.listdir(out / "shapes" / "corres")) == ["c.sym.vts", "c.vts", "d.sym.vts", "d.vts"]
    assert sorted(f for f in os.listdir(out / "shapes") if f.endswith(".off")) == ["a.off", "b.off", "c.off", "d.off"]
    assert (out / "test_pairs.txt").read_text().split() == ["c", "d"]
    assert (out / "train.txt").read_text().split() == ["a", "b"]
    rc, _, err = _run("make_subset.py", "--data_root", str(data), "--train", "a,c", "--test", "c,d",
                      "--out", str(tmp_path / "sub2"))
    _assert_one_clear_line(rc, err, "c")
    assert not (tmp_path / "sub2").exists()
