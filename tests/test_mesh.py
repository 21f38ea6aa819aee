import os
import warnings

import numpy as np
import pytest

from dfmjax.mesh import Mesh, MeshError, load_mesh, normalize_area, save_off, total_area, validate_mesh


def _tetra():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return Mesh(v, f, "tetra")


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_roundtrip_keeps_vertex_order(tmp_path):
    m = _tetra()
    perm = np.array([2, 0, 3, 1])
    inv = np.argsort(perm)
    m2 = Mesh(m.vertices[perm], inv[m.faces], "perm")
    p = str(tmp_path / "perm.off")
    save_off(p, m2)
    back = load_mesh(p)
    np.testing.assert_allclose(back.vertices, m2.vertices)
    np.testing.assert_array_equal(back.faces, m2.faces)
    assert back.name == "perm"


def test_mesh_is_immutable():
    m = _tetra()
    with pytest.raises(Exception):
        m.vertices[0, 0] = 5.0
    with pytest.raises(Exception):
        m.name = "x"


def test_normalize_area():
    m = normalize_area(_tetra().replace(vertices=_tetra().vertices * 7.0))
    assert abs(total_area(m) - 1.0) < 1e-12


@pytest.mark.parametrize(
    "name,text,problem",
    [
        ("empty.off", "", "empty"),
        ("garbage.off", "this is not a mesh\n1 2\n", "cannot be read"),
        ("nan.off", "OFF\n4 4 0\n0 0 0\n1 0 0\nnan 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n", "NaN"),
        ("range.off", "OFF\n4 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 9\n", "out of range"),
        ("degen.off", "OFF\n5 5 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n2 0 0\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n3 0 1 4\n", "degenerate"),
        ("iso.off", "OFF\n5 4 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n5 5 5\n3 0 2 1\n3 0 1 3\n3 0 3 2\n3 1 2 3\n", "isolated"),
    ],
)
def test_bad_files_raise_one_clear_error(tmp_path, name, text, problem):
    p = _write(tmp_path, name, text)
    with pytest.raises(MeshError) as e:
        load_mesh(p)
    assert problem in str(e.value)
    assert name in str(e.value)


def test_missing_file():
    with pytest.raises(MeshError, match="no such mesh file"):
        load_mesh("/nonexistent/shape.off")


def test_non_manifold_edge():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1]], float)
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 1, 4]])  # edge 0-1 in three faces
    with pytest.raises(MeshError, match="non-manifold"):
        validate_mesh(Mesh(v, f, "nm"), "nm.off")


def test_components_warn_not_fail():
    t = _tetra()
    v = np.concatenate([t.vertices, t.vertices + 5])
    f = np.concatenate([t.faces, t.faces + 4])
    with pytest.warns(UserWarning, match="2 connected components"):
        validate_mesh(Mesh(v, f, "two"))


def test_ply_and_obj_through_trimesh(tmp_path):
    import trimesh

    m = _tetra()
    for ext in ("ply", "obj"):
        p = str(tmp_path / f"t.{ext}")
        trimesh.Trimesh(m.vertices, m.faces, process=False).export(p)
        back = load_mesh(p)
        np.testing.assert_allclose(back.vertices, m.vertices)
        np.testing.assert_array_equal(back.faces, m.faces)
