"""The benchmarks' uniform subdivision (benchmarks/_subdivide.py), which makes the large
meshes of bench_zoomout_scale.py and bench_zoomout_memory.py: conforming, same surface,
same orientation, input vertices first."""

import os
import sys

import numpy as np
import pytest
import trimesh

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))

from _subdivide import subdivide  # noqa: E402


@pytest.mark.parametrize("s", [1, 2, 3, 5])
def test_subdivision_is_a_conforming_refinement_of_the_same_surface(s):
    m = trimesh.creation.icosphere(1)
    v, f = subdivide(m.vertices, m.faces, s)
    n, n_e, n_f = len(m.vertices), len(m.edges_unique), len(m.faces)
    assert len(v) == n + (s - 1) * n_e + (s - 1) * (s - 2) // 2 * n_f
    assert len(f) == s * s * n_f
    assert np.array_equal(v[:n], m.vertices)  # input vertices keep their indices
    assert np.array_equal(np.unique(f), np.arange(len(v)))  # every vertex used, none duplicated
    r = trimesh.Trimesh(v, f, process=False)
    assert r.is_watertight and r.is_winding_consistent  # shared edge points: no T-junctions
    assert r.area == pytest.approx(m.area, rel=1e-12)  # flat pieces of the same triangles
    assert r.volume == pytest.approx(m.volume, rel=1e-12)  # same orientation (outward)
    # Face t of the output lies inside input face t // s^2: barycentric coordinates in [0, 1], no offset.
    tri = m.vertices[m.faces][np.arange(len(f)) // (s * s)]  # (m s^2, 3, 3) parent corners
    E = np.stack([tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]], -1)  # (m s^2, 3, 2)
    for corner in range(3):
        rel = v[f[:, corner]] - tri[:, 0]
        uw = np.einsum("fij,fj->fi", np.linalg.pinv(E), rel)  # (m s^2, 2)
        assert np.allclose(np.einsum("fij,fj->fi", E, uw), rel, atol=1e-12)
        assert uw.min() > -1e-12 and uw.sum(1).max() < 1 + 1e-12


def test_subdivision_factor_is_checked():
    m = trimesh.creation.icosphere(0)
    with pytest.raises(ValueError, match="factor"):
        subdivide(m.vertices, m.faces, 0)
