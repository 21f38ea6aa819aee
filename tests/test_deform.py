"""Deformation augmentation (dfmjax.deform, experiments/make_deformed.py)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from dfmjax.deform import DeformConfig, edge_strain, smooth_deformation
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, face_normals, save_off, validate_mesh

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _ellipsoid(scale=1.0) -> Mesh:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(s.vertices)
    v = v + 0.3 * np.stack([v[:, 1] ** 2, v[:, 2] ** 3, v[:, 0] * v[:, 1]], axis=1)  # no symmetry: signs well defined
    return Mesh(v * [3.0, 2.4, 1.8] * scale + [5.0, -2.0, 1.0], np.asarray(s.faces), "ellipsoid")


def test_same_faces_deterministic_and_a_real_change():
    m = _ellipsoid()
    a, st = smooth_deformation(m, 7)
    b, _ = smooth_deformation(m, 7)
    c, _ = smooth_deformation(m, 8)
    validate_mesh(a)
    assert np.array_equal(a.faces, m.faces) and a.vertices.shape == m.vertices.shape
    assert np.array_equal(a.vertices, b.vertices)
    assert not np.allclose(a.vertices, c.vertices)
    assert 0.01 < st["edge_strain"] < 0.5
    assert st["flipped"] <= DeformConfig().max_flipped
    folded = np.mean(np.sum(face_normals(a) * face_normals(m), axis=1) <= 0)
    assert folded == pytest.approx(st["flipped"])
    # the deformed shape stays where the input was and about its size (scale of the input kept)
    assert np.linalg.norm(a.vertices.mean(0) - m.vertices.mean(0)) < 0.5
    assert 0.7 < np.ptp(a.vertices, axis=0).max() / np.ptp(m.vertices, axis=0).max() < 1.4


def test_strength_grows_with_amplitude_and_does_not_depend_on_scale():
    m = _ellipsoid()
    weak = smooth_deformation(m, 1, DeformConfig(amplitude=0.01, n_balls=0))[1]["edge_strain"]
    strong = smooth_deformation(m, 1, DeformConfig(amplitude=0.04, n_balls=0))[1]["edge_strain"]
    assert strong > 2 * weak > 0
    big = smooth_deformation(_ellipsoid(1000.0), 1, DeformConfig(amplitude=0.04, n_balls=0))[1]["edge_strain"]
    assert big == pytest.approx(strong, rel=1e-3)


def test_edge_strain_is_zero_for_a_similarity_and_refuses_other_faces():
    m = _ellipsoid()
    assert edge_strain(m, m.replace(vertices=m.vertices * 3.0 + 1.0)) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(DfmError, match="faces"):
        edge_strain(m, m.replace(faces=m.faces[::-1]))


def test_bad_configuration_and_tiny_mesh_are_refused():
    with pytest.raises(DfmError, match="configuration"):
        smooth_deformation(_ellipsoid(), 0, DeformConfig(amplitude=-1.0))
    tet = Mesh(np.eye(4, 3), np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]]), "tet")
    with pytest.raises(DfmError, match="tet"):
        smooth_deformation(tet, 0)


def test_make_deformed_writes_copies_with_the_source_ground_truth_and_resumes(tmp_path):
    import trimesh

    from dfmjax.datasets import ShapeDataset

    src = tmp_path / "data"
    (src / "shapes" / "corres").mkdir(parents=True)
    ico = trimesh.creation.icosphere(subdivisions=2)
    idx = np.arange(1, len(ico.vertices) + 1)
    for i, name in enumerate(("a", "b", "c", "t")):
        save_off(str(src / "shapes" / f"{name}.off"), Mesh(ico.vertices * (1 + 0.1 * i), ico.faces, name))
        (src / "shapes" / "corres" / f"{name}.vts").write_text("\n".join(map(str, idx)) + "\n")
        (src / "shapes" / "corres" / f"{name}.sym.vts").write_text("\n".join(map(str, idx[::-1])) + "\n")
    (src / "train.txt").write_text("a\nb\nc\n")
    (src / "val.txt").write_text("c\n")
    (src / "test.txt").write_text("t\n")
    out = tmp_path / "deform"
    cmd = [sys.executable, os.path.join(REPO, "experiments", "make_deformed.py"), "--data_root", str(src),
           "--out", str(out), "--copies", "2"]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    ds = ShapeDataset(str(out))
    assert ds.split("train") == ["a", "b", "c", "a_d0", "a_d1", "b_d0", "b_d1"]
    assert ds.split("val") == ["c"] and ds.split("test") == ["t"]
    assert np.array_equal(ds.mesh("a_d1").faces, ds.mesh("a").faces)
    assert not np.allclose(ds.mesh("a_d1").vertices, ds.mesh("a").vertices)
    assert np.array_equal(ds.landmarks("a_d1"), ds.landmarks("a"))
    assert np.array_equal(ds.sym_landmarks("b_d0"), ds.sym_landmarks("b"))
    before = (out / "shapes" / "a_d0.off").read_bytes()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert (out / "shapes" / "a_d0.off").read_bytes() == before
    r = subprocess.run(cmd[:-1] + ["0"], capture_output=True, text=True, cwd=REPO)
    assert r.returncode != 0 and "--copies" in r.stderr and "Traceback" not in r.stderr
