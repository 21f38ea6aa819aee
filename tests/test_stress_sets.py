"""Stress sets (dfmjax.stress_sets, experiments/make_stress_sets.py) on a small generated dataset."""

import filecmp
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from dfmjax import synthetic
from dfmjax.datasets import ShapeDataset, read_pairs
from dfmjax.errors import DfmError
from dfmjax.mesh import _read_off
from dfmjax.orientation import OrientationWarning
from dfmjax.stress_sets import STRESSES, inverse_rotations, write_stress_set

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    return synthetic.write_family(str(tmp_path_factory.mktemp("stress") / "fam"), n_train=1, n_test=3, n_subdiv=1)


@pytest.fixture(scope="module")
def sets(family, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("stress_out"))
    return out, {s: write_stress_set(family, out, s, seed=7, levels=(1, 5), progress=False) for s in STRESSES}


def _pdist(v):
    return np.linalg.norm(v[:, None] - v[None], axis=-1)


@pytest.mark.filterwarnings("ignore::dfmjax.orientation.OrientationWarning")  # the flipped set, on purpose
def test_layout_pairs_and_ground_truth(family, sets):
    src = ShapeDataset(family)
    names = src.split("test")
    for stress, d in sets[1].items():
        assert os.path.basename(d) == f"fam_{stress}"
        ds = ShapeDataset(d)
        stressed = ds.split("test")
        assert ds.split("train") == [] and stressed and all("__" in n for n in stressed)
        pairs = ds.pairs(os.path.join(d, "pairs.txt"))
        # canonical source -> a stressed copy of ANOTHER test shape
        for a, b in pairs:
            assert a in names and b in stressed and b.split("__")[0] != a
            for kind in ("direct", "symmetric"):
                gt = ds.ground_truth(a, b, kind)
                assert len(gt.src) == len(gt.tgt) > 0
        if stress != "resampled":
            assert sorted(pairs) == sorted((a, f"{b}__{stress}") for a in names for b in names if a != b)
            for n in names:  # vertex order kept: the source's ground truth, byte for byte
                for suf in (".vts", ".sym.vts"):
                    assert filecmp.cmp(os.path.join(src.corres_dir, n + suf),
                                       os.path.join(ds.corres_dir, f"{n}__{stress}{suf}"), shallow=False)
        # the canonical copies are the source files, byte for byte
        for n in names:
            assert filecmp.cmp(src.mesh_path(n), ds.mesh_path(n), shallow=False)
        meta = json.load(open(os.path.join(d, "stress.json")))
        assert meta["complete"] and meta["n_pairs"] == len(pairs)
        assert all(os.path.isfile(os.path.join(d, p)) for p in meta["files"])


def test_rigid_transforms(family, sets):
    src = ShapeDataset(family)
    d = sets[1]
    so3, rs = ShapeDataset(d["so3"]), ShapeDataset(d["rigid_scale"])
    meta_rs = {s["base"]: s for s in json.load(open(os.path.join(d["rigid_scale"], "stress.json")))["shapes"]}
    rotations = []
    for n in src.split("test"):
        v = src.mesh(n).vertices
        idx = np.arange(0, len(v), 7)
        w = so3.mesh(f"{n}__so3").vertices
        np.testing.assert_allclose(_pdist(w[idx]), _pdist(v[idx]), atol=1e-6)  # a rigid motion
        np.testing.assert_allclose(w.mean(0), v.mean(0), atol=1e-6)  # about the centroid
        R, *_ = np.linalg.lstsq(v - v.mean(0), w - w.mean(0), rcond=None)
        assert np.linalg.det(R) > 0.99  # a rotation, not a reflection
        rotations.append(R)
        np.testing.assert_array_equal(so3.mesh(f"{n}__so3").faces, src.mesh(n).faces)
        u = rs.mesh(f"{n}__rigid_scale").vertices
        s = meta_rs[n]["scale"]
        assert 0.1 <= s <= 10
        np.testing.assert_allclose(_pdist(u[idx]), s * _pdist(v[idx]), rtol=1e-6, atol=1e-6)
        diag = np.linalg.norm(u.max(0) - u.min(0))
        assert np.linalg.norm(u.mean(0) - v.mean(0)) <= 10 * diag + 1e-6
    assert not np.allclose(rotations[0], rotations[1])  # each shape its own rotation
    # the manifest's inverse rotations undo the stress: (w - c) R = v - c
    inv = inverse_rotations(d["so3"])
    for n in src.split("test"):
        v, w = src.mesh(n).vertices, so3.mesh(f"{n}__so3").vertices
        np.testing.assert_allclose((w - w.mean(0)) @ inv[f"{n}__so3"].T, v - v.mean(0), atol=1e-6)
    assert inverse_rotations(family) == {}  # no stress.json: nothing to undo


def test_inverse_rotations_refuses_a_broken_manifest(tmp_path):
    (tmp_path / "stress.json").write_text('{"shapes": [{"name": "a", "rotation": [[1, 0], [0, 1]]}]}')
    with pytest.raises(DfmError, match="stress.json.*not 3 x 3"):
        inverse_rotations(str(tmp_path))
    (tmp_path / "stress.json").write_text("{not json")
    with pytest.raises(DfmError, match="stress.json: not a stress-set manifest"):
        inverse_rotations(str(tmp_path))


def test_flipped_files_are_rewound_and_restored_on_load(family, sets):
    src = ShapeDataset(family)
    ds = ShapeDataset(sets[1]["flipped"])
    for n in src.split("test"):
        _, f = _read_off(ds.mesh_path(f"{n}__flipped"))
        np.testing.assert_array_equal(f, src.mesh(n).faces[:, ::-1])
        with pytest.warns(OrientationWarning, match="flipped"):
            m = ds.mesh(f"{n}__flipped")
        np.testing.assert_array_equal(m.faces, src.mesh(n).faces)


def test_resampled_levels_masks_and_cycle(family, sets):
    ds = ShapeDataset(sets[1]["resampled"])
    names = ShapeDataset(family).split("test")
    assert sorted(ds.split("test")) == sorted(f"{n}__sampling_{lv}" for n in names for lv in (1, 5))
    for s in ds.split("test"):
        assert os.path.isfile(os.path.join(ds.corres_dir, s + ".mask"))
        assert ds.landmark_mask(s).all()  # resampling keeps every landmark
    levels = [int(b.rsplit("_", 1)[1]) for _, b in read_pairs(os.path.join(sets[1]["resampled"], "pairs.txt"))]
    assert len(levels) == 6 and levels.count(1) == levels.count(5) == 3


def test_deterministic_reuse_and_refusal(family, sets, tmp_path):
    out, d = sets
    meta = os.path.join(d["so3"], "stress.json")
    mtime = os.path.getmtime(meta)
    assert write_stress_set(family, out, "so3", seed=7, progress=False) == d["so3"]
    assert os.path.getmtime(meta) == mtime  # complete set with the same parameters: reused
    again = write_stress_set(family, str(tmp_path / "a"), "so3", seed=7, progress=False)
    for n in ShapeDataset(again).names:
        assert filecmp.cmp(ShapeDataset(again).mesh_path(n), ShapeDataset(d["so3"]).mesh_path(n), shallow=False)
    other = write_stress_set(family, str(tmp_path / "b"), "so3", seed=8, progress=False)
    assert not filecmp.cmp(os.path.join(other, "shapes", "synth_001__so3.off"),
                           os.path.join(again, "shapes", "synth_001__so3.off"), shallow=False)
    (tmp_path / "c" / "fam_flipped").mkdir(parents=True)
    (tmp_path / "c" / "fam_flipped" / "mine.txt").write_text("user data")
    with pytest.raises(DfmError, match="refusing"):
        write_stress_set(family, str(tmp_path / "c"), "flipped", progress=False)
    with pytest.raises(DfmError, match="unknown stress"):
        write_stress_set(family, str(tmp_path / "d"), "shear", progress=False)


def test_script(family, tmp_path):
    script = os.path.join(REPO, "experiments", "make_stress_sets.py")
    env = dict(os.environ, DFMJAX_CACHE=str(tmp_path / "cache"))
    r = subprocess.run([sys.executable, script, "--data_root", family, "--out", str(tmp_path / "out"),
                        "--sets", "so3,flipped", "--noprogress"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(tmp_path / "out")) == ["fam_flipped", "fam_so3"]
    r = subprocess.run([sys.executable, script, "--data_root", family, "--out", str(tmp_path / "bad"),
                        "--sets", "shear"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode != 0 and "error: --sets: unknown stress shear" in r.stderr
    assert not os.path.exists(tmp_path / "bad")
