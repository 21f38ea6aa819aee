"""dfmjax.pruned_nn: the tiles partition the kept points into compact groups, the branch-and-bound
search returns the exact nearest neighbours (to float32 rounding), and ZoomOut gives the same
maps with it as with brute force."""

import jax.numpy as jnp
import numpy as np
import pytest

from dfmjax import zoomout as zo
from dfmjax.mesh import Mesh
from dfmjax.pointmaps import p2p_from_fmap
from dfmjax.pruned_nn import nn_pruned, spatial_tiles
from dfmjax.spectral import laplacian_basis


def _curve_points(rng, n, d=30, noise=0.02):
    """Points near a curve winding through d dimensions: clustered, as spectral embeddings are."""
    t = rng.uniform(0, 10, n)
    x = np.stack([np.sin(t * (i + 1) / 7 + i) for i in range(d)], 1)
    return (x + noise * rng.standard_normal((n, d))).astype(np.float32)


def test_spatial_tiles_partition_the_kept_points_into_compact_tiles():
    rng = np.random.default_rng(0)
    x = _curve_points(rng, 3000)
    mask = (rng.uniform(size=3000) > 0.2).astype(np.float32)
    tiles = np.asarray(spatial_tiles(jnp.asarray(x[:, :20]), jnp.asarray(mask), tile=64))
    assert tiles.shape[0] == 64 and tiles.shape[1] <= 64  # 2^6 tiles: 3000 / 64 > 32
    kept = tiles[tiles >= 0]
    np.testing.assert_array_equal(np.sort(kept), np.flatnonzero(mask))  # every kept point once
    # compact: a tile's points are far closer together than a random group of the same size
    def spread(groups):
        return np.mean([np.linalg.norm(x[g] - x[g].mean(0), axis=1).mean() for g in groups if len(g) > 1])
    ours = spread([t[t >= 0] for t in tiles])
    shuffled = rng.permutation(kept)
    rand = spread(np.array_split(shuffled, len(tiles)))
    assert ours < 0.3 * rand, (ours, rand)


@pytest.mark.parametrize("tile,chunk", [(64, 32), (256, 128)])
def test_pruned_search_finds_the_exact_nearest_neighbours(tile, chunk):
    rng = np.random.default_rng(1)
    x, y = _curve_points(rng, 5000), _curve_points(rng, 2001)
    mask = (rng.uniform(size=5000) > 0.1).astype(np.float32)
    got = np.asarray(nn_pruned(jnp.asarray(x), jnp.asarray(y), jnp.asarray(mask), tile=tile, chunk=chunk))
    assert got.shape == (2001,) and mask[got].all()  # never a masked point
    x64, y64 = x.astype(np.float64), y.astype(np.float64)
    d = ((y64[:, None, :] - x64[None, :, :]) ** 2).sum(-1)
    d[:, mask == 0] = np.inf
    best = d.min(1)
    found = d[np.arange(len(y)), got]
    # exact up to the float32 rounding of |x|^2 - 2 x.y + |y|^2 (about 1e-6 of the norms)
    scale = (y64 ** 2).sum(1) + (x64[got] ** 2).sum(1)
    assert np.all(found - best <= 1e-5 * scale), np.max((found - best) / scale)
    assert np.mean(got == d.argmin(1)) > 0.99


def test_zoomout_and_the_read_out_with_the_pruned_search_give_brute_forces_maps():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4)  # 2,562 vertices: 16 tiles of <= 256
    v = s.vertices * np.array([1.0, 0.7, 0.5])
    v = v * (1.0 + 0.2 * np.sin(3 * v[:, [0]] + 1.0) * np.cos(2 * v[:, [1]]))
    basis = laplacian_basis(Mesh(v, s.faces, "bumpy-ellipsoid"), 40, use_cache=False)
    ev, mass = basis.evecs.astype(np.float32), basis.mass.astype(np.float32)
    perm = np.random.default_rng(2).permutation(len(v))  # b is a vertex-permuted copy of a: C_ab = I
    C0 = np.eye(12, dtype=np.float32) + 0.2 * np.random.default_rng(3).standard_normal((12, 12)).astype(np.float32)
    out = {nn: zo.zoomout(C0, ev, ev[perm], k_end=40, step=4, mass_b=mass[perm], nn=nn) for nn in ("brute", "pruned")}
    p_brute, p_pruned = (np.asarray(out[nn][1]) for nn in ("brute", "pruned"))
    assert np.mean(p_brute == p_pruned) > 0.99
    np.testing.assert_allclose(np.asarray(out["pruned"][0]), np.asarray(out["brute"][0]), atol=0.02)
    C = np.asarray(out["brute"][0])  # one read-out, as p2p_from_fmap gives the raw maps
    p2p = {nn: np.asarray(p2p_from_fmap(C, ev, ev[perm], nn=nn)) for nn in ("brute", "pruned")}
    assert np.mean(p2p["brute"] == p2p["pruned"]) > 0.99
    with pytest.raises(ValueError, match="nn must be"):
        zo.zoomout(C0, ev, ev[perm], k_end=40, nn="kdtree")
