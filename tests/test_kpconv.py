"""KPConv backbone: the convolution against a naive reference, the pyramid, padding,
point-order independence, gradients, augmentation, configurations.

Small on purpose: a 642-vertex ellipsoid, a 3-level network of width 8, and
three JAX compilations of the network (init, a vmapped value-and-gradient that
also gives the outputs, a single forward) shared through a module-scope fixture.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from dfmjax.features import get_backbone
from dfmjax.features import kpconv as K
from dfmjax.features import kpconv_ops
from dfmjax.features import pyramid as P
from dfmjax.mesh import Mesh

# --------------------------------------------------------------------------- helpers


def _ellipsoid(axes=(1.0, 0.6, 0.45), bump=0.0, seed=0, name="ell"):
    s = trimesh.creation.icosphere(subdivisions=3)
    v = np.asarray(s.vertices) * np.asarray(axes)
    if bump:
        rng = np.random.default_rng(seed)
        v = v * (1.0 + bump * rng.standard_normal((len(v), 1)))
    return Mesh(v, np.asarray(s.faces), name)


def _permuted(mesh, seed=1):
    rng = np.random.default_rng(seed)
    perm = rng.permutation(mesh.n_vertices)  # new vertex j is old vertex perm[j]
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    faces = inv[mesh.faces][rng.permutation(mesh.n_faces)]
    return Mesh(mesh.vertices[perm], faces, mesh.name + "_perm"), perm


def naive_kpconv(query, support, neighbors, feats, kernel, kpoints, extent):
    """Per-point float64 loop: out[q] = sum_h sum_k max(0, 1-|y_h-x_q-kp_k|/s) f_h W_k."""
    Q = len(query)
    S = len(support)
    out = np.zeros((Q, kernel.shape[2]))
    for q in range(Q):
        for h in range(neighbors.shape[1]):
            j = neighbors[q, h]
            if j >= S:
                continue
            for k in range(len(kpoints)):
                d = np.linalg.norm(support[j] - query[q] - kpoints[k])
                w = max(0.0, 1.0 - d / extent)
                if w > 0:
                    out[q] += w * feats[j] @ kernel[k]
    return out


TINY = K.KPConvConfig(
    first_subsampling_dl=0.08,
    num_levels=3,
    first_features=8,
    out_dim=6,
    num_kernel_points=15,
)


# --------------------------------------------------------------------------- the convolution


def test_kpconv_matches_naive_reference():
    rng = np.random.default_rng(0)
    extent = 0.05
    support = rng.uniform(0, 0.25, (70, 3))
    query = rng.uniform(0, 0.25, (40, 3))
    nbr = P.radius_neighbors(query, support, 2.5 * extent, limit=14)
    assert (nbr == len(support)).any() and (nbr < len(support)).sum() > 200  # shadows and real neighbours
    kp = K.kernel_disposition(15, 42) * 1.5 * extent
    feats = rng.standard_normal((70, 5))
    kernel = rng.standard_normal((15, 5, 7)) / 4
    ref = naive_kpconv(query, support, nbr, feats, kernel, kp, extent)
    f = jax.jit(K.kpconv, static_argnums=6)
    args32 = [jnp.asarray(a, jnp.float32) for a in (query, support)] + [jnp.asarray(nbr)]
    args32 += [jnp.asarray(a, jnp.float32) for a in (feats, kernel, kp)]
    out = np.asarray(f(*args32, extent))
    assert np.abs(ref).max() > 0.5  # non-trivial outputs
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5)
    # vmapped over two "shapes" gives each one's result
    q32, s32, n32, f32, k32, kp32 = args32
    # a second "shape": the same supports and features in reverse order
    both = jax.vmap(K.kpconv, in_axes=(0, 0, 0, 0, None, None, None))(
        jnp.stack([q32, q32]), jnp.stack([s32, s32[::-1]]), jnp.stack([n32, n32]),
        jnp.stack([f32, f32[::-1]]), k32, kp32, extent,
    )
    np.testing.assert_allclose(np.asarray(both[0]), out, rtol=1e-6, atol=1e-6)
    ref_rev = naive_kpconv(query, support[::-1], nbr, feats[::-1], kernel, kp, extent)
    np.testing.assert_allclose(np.asarray(both[1]), ref_rev, rtol=1e-5, atol=1e-5)


def test_kernel_disposition_is_deterministic_and_spread():
    a = K.kernel_disposition(15, 42)
    kpconv_ops._kernel_disposition_cached.cache_clear()
    b = K.kernel_disposition(15, 42)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (15, 3)
    np.testing.assert_array_equal(a[0], 0.0)
    r = np.linalg.norm(a[1:], axis=1)
    assert abs(r.mean() - 1.0) < 1e-5
    d = np.linalg.norm(a[:, None] - a[None], axis=-1) + 10 * np.eye(15)
    assert d.min() > 0.7  # well spread (no two kernel points close together)
    c = K.kernel_disposition(15, 7)
    assert np.abs(np.sort(np.linalg.norm(c, axis=1)) - np.sort(np.linalg.norm(a, axis=1))).max() < 1e-3


def test_masked_max_pool_and_upsample_shadows():
    f = jnp.asarray([[1.0, -5.0], [-2.0, -1.0], [3.0, -4.0]])
    pools = jnp.asarray([[0, 1, 3], [3, 3, 3], [2, 1, 0]])
    out = np.asarray(K.masked_max_pool(f, pools))
    np.testing.assert_array_equal(out, [[1.0, -1.0], [0.0, 0.0], [3.0, -1.0]])
    up = np.asarray(K.nearest_upsample(f, jnp.asarray([2, 3, 0])))
    np.testing.assert_array_equal(up, [[3.0, -4.0], [0.0, 0.0], [1.0, -5.0]])


# --------------------------------------------------------------------------- the pyramid (numpy)


def _naive_grid(points, dl):
    origin = np.floor(points.min(0) / dl) * dl
    cells = {}
    for p in points:
        cells.setdefault(tuple(np.floor((p - origin) / dl).astype(int)), []).append(p)
    return np.array([np.mean(cells[c], axis=0) for c in sorted(cells)])


def test_grid_subsample_barycentres_and_order_independence():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(500, 3))
    g = P.grid_subsample(pts, 0.4)
    np.testing.assert_allclose(g, _naive_grid(pts, 0.4), atol=1e-12)
    g2 = P.grid_subsample(pts[rng.permutation(500)], 0.4)
    np.testing.assert_array_equal(g, g2)  # bit for bit


def test_pyramid_structure():
    mesh = _ellipsoid()
    pyr = P.build_pyramid(mesh.vertices, mesh.faces, first_dl=0.08, num_levels=3, conv_radius=2.5,
                          neighbor_limits=(12, 20, 40), pool_limits=(10, 30))
    from dfmjax.mesh import normalize_area

    v = normalize_area(mesh).vertices
    lv = [pyr["xyz"]] + [pyr[f"points_{l}"] for l in (1, 2)]
    assert [len(x) for x in lv] == sorted([len(x) for x in lv], reverse=True)
    for l in range(3):
        pts = lv[l].astype(np.float64)
        r = 2.5 * 0.08 * 2**l
        nb = pyr[f"neighbors_{l}"]
        assert nb.dtype == np.int32 and nb.shape == (len(pts), (12, 20, 40)[l])
        D = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
        for q in range(0, len(pts), 7):
            real = nb[q][nb[q] < len(pts)]
            assert np.all(nb[q][len(real):] == len(pts))  # shadows only at the end
            inside = np.flatnonzero(D[q] <= r + 1e-6)
            want = inside[np.argsort(D[q, inside], kind="stable")][: nb.shape[1]]
            np.testing.assert_allclose(D[q, real], D[q, want], atol=1e-5)  # the nearest ones, sorted
        if l < 2:
            coarse = lv[l + 1].astype(np.float64)
            pl = pyr[f"pools_{l}"]
            assert pl.shape[0] == len(coarse)
            Dc = np.linalg.norm(coarse[:, None] - pts[None], axis=-1)
            ok = pl < len(pts)
            assert np.all(Dc[np.nonzero(ok)[0], pl[ok]] <= r + 1e-5)
            up = pyr[f"upsamples_{l}"]
            Du = np.linalg.norm(pts[:, None] - coarse[None], axis=-1)
            np.testing.assert_allclose(Du[np.arange(len(pts)), up], Du.min(1), atol=1e-6)  # nearest (ties exist)
    Dv = np.linalg.norm(lv[0][:, None].astype(np.float64) - v[None], axis=-1)
    np.testing.assert_allclose(Dv[np.arange(len(Dv)), pyr["vertex_idx"]], Dv.min(1), atol=1e-6)
    np.testing.assert_allclose(Dv[pyr["vertex_to_point"], np.arange(len(v))], Dv.min(0), atol=1e-6)


def test_calibrate_is_the_quantile_of_counts():
    meshes = [_ellipsoid(), _ellipsoid((1.0, 0.8, 0.3), 0.02)]
    cfg = K.calibrate(meshes, TINY, keep_ratio=0.8)
    assert len(cfg.neighbor_limits) == 3 and len(cfg.pool_limits) == 2
    # level 0, brute force
    from dfmjax.mesh import normalize_area

    counts = []
    for m in meshes:
        p0 = P.grid_subsample(normalize_area(m).vertices, 0.08)
        D = np.linalg.norm(p0[:, None] - p0[None], axis=-1)
        counts.append((D <= 2.5 * 0.08).sum(1))
    assert cfg.neighbor_limits[0] == int(np.ceil(np.quantile(np.concatenate(counts), 0.8)))
    assert cfg.neighbor_limits[0] < max(c.max() for c in counts)  # it does crop some rows
    inp = K.preprocess(meshes[0], None, cfg)
    s = K.sizes(inp)
    assert [s["h0"], s["h1"], s["h2"]] == list(cfg.neighbor_limits)
    assert [s["g0"], s["g1"]] == list(cfg.pool_limits)


def test_preprocess_is_cached_and_keyed_by_content(fresh_cache):
    mesh = _ellipsoid(name="cache_me")
    a = K.preprocess(mesh, None, TINY)
    d = os.path.join(fresh_cache, "kpconv_pyramid")
    n_files = len(os.listdir(d))
    assert n_files >= 1  # the first call wrote its entry
    b = K.preprocess(mesh, None, TINY)
    assert len(os.listdir(d)) == n_files
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    c = K.preprocess(mesh, None, TINY.replace(first_subsampling_dl=0.1))
    assert len(os.listdir(d)) == n_files + 1 and len(c["xyz"]) != len(a["xyz"])
    assert a["xyz"].dtype == np.float32 and a["vertex_idx"].dtype == np.int32
    assert a["vertex_to_point"].shape == (mesh.n_vertices,)


def test_pad_rewrites_shadows_and_masks():
    inp = K.preprocess(_ellipsoid(), None, TINY)
    s = K.sizes(inp)
    big = {k: v + 5 for k, v in s.items()}
    out = K.pad(inp, big)
    p0, P0 = s["p"], big["p"]
    assert out["mask"].shape == (P0,) and out["mask"].sum() == p0
    nb = out["neighbors_0"]
    assert nb.shape == (P0, big["h0"])
    assert np.all(nb[p0:] == P0)  # padded rows: only the shadow
    real = nb[:p0]
    np.testing.assert_array_equal(np.where(real == P0, -1, real)[:, : s["h0"]],
                                  np.where(inp["neighbors_0"] == p0, -1, inp["neighbors_0"]))
    assert np.all(real[:, s["h0"]:] == P0) and real.max() == P0
    up = out["upsamples_0"]
    assert np.all(up[p0:] == big["p1"]) and np.all(up[:p0] < s["p1"])
    assert np.all(out["pools_1"][s["p2"]:] == big["p1"])
    with pytest.raises(Exception):
        K.pad(inp, {**s, "p": s["p"] - 1})


# --------------------------------------------------------------------------- the network


@pytest.fixture(scope="module")
def net():
    """Tiny calibrated config, three padded inputs (A, A permuted, B) and compiled functions.

    Three compilations of the network in all: init, one value-and-gradient over
    the batch (which also gives the outputs), one forward of A at its own size.
    """
    A = _ellipsoid(name="A")
    Ap, perm = _permuted(A)
    B = _ellipsoid((1.0, 0.75, 0.35), 0.03, name="B")
    cfg = K.calibrate([A, B], TINY)
    raw = [K.preprocess(m, None, cfg) for m in (A, Ap, B)]
    S = {}
    for r in raw:
        for k, v in K.sizes(r).items():
            S[k] = max(S.get(k, 0), v)
    S_big = {k: v + (9 if k.startswith("p") or k == "n" else 2) for k, v in S.items()}
    padded = [K.pad(r, S_big) for r in raw]
    # padding content must not matter: fill padded coordinates with junk
    rng = np.random.default_rng(5)
    for d in padded:
        for key, mkey in [("xyz", "mask")] + [(f"points_{l}", f"mask_{l}") for l in (1, 2)]:
            junk = rng.normal(0, 3.0, d[key].shape).astype(np.float32)
            d[key] = np.where(d[mkey][:, None] > 0, d[key], junk)
    batch = {k: jnp.stack([jnp.asarray(d[k]) for d in padded]) for k in padded[0]}
    own = {k: jnp.asarray(v) for k, v in K.pad(raw[0], K.sizes(raw[0])).items()}
    model = K.Backbone(cfg)
    init = jax.jit(model.init)
    params = init(jax.random.PRNGKey(0), own)
    proj = jax.random.normal(jax.random.PRNGKey(1), (S_big["p"], cfg.out_dim))

    def loss(p):
        o = jax.vmap(lambda x: model.apply(p, x))(batch)
        return jnp.sum(jnp.sin(o * proj[None])), o

    (_, out), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(params)
    fwd_one = jax.jit(model.apply)
    return dict(cfg=cfg, raw=raw, S=S, S_big=S_big, batch=batch, own=own, model=model, init=init,
                params=params, grads=grads, fwd_one=fwd_one, out=np.asarray(out), perm=perm)


def test_backbone_output_shape_and_zero_padding(net):
    out = net["out"]
    P0 = net["S_big"]["p"]
    assert out.shape == (3, P0, net["cfg"].out_dim) and out.dtype == np.float32
    assert np.all(np.isfinite(out))
    for i in range(3):
        p = len(net["raw"][i]["xyz"])
        np.testing.assert_array_equal(out[i, p:], 0.0)
        assert np.abs(out[i, :p]).max() > 0.1
    # the two different shapes give different descriptors
    assert not np.allclose(out[0, :50], out[2, :50], atol=1e-2)


def test_padding_does_not_change_real_outputs(net):
    o = np.asarray(net["fwd_one"](net["params"], net["own"]))
    p = len(net["raw"][0]["xyz"])
    assert o.shape[0] == p
    np.testing.assert_allclose(net["out"][0, :p], o, rtol=1e-5, atol=1e-5)


def test_outputs_do_not_depend_on_point_order(net):
    (rA, rAp, _), perm = net["raw"], net["perm"]
    np.testing.assert_allclose(rA["xyz"], rAp["xyz"], atol=1e-6)  # same sub-sampled points, same order
    dA = net["out"][0][rA["vertex_to_point"]]  # descriptors on A's vertices
    dAp = net["out"][1][rAp["vertex_to_point"]]  # on the permuted vertices
    np.testing.assert_allclose(dAp, dA[perm], rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(perm[rAp["vertex_idx"]], rA["vertex_idx"])


def test_gradients_reach_every_parameter(net):
    leaves = jax.tree_util.tree_leaves_with_path(net["grads"])
    assert len(leaves) == len(jax.tree_util.tree_leaves(net["params"])) > 20
    for path, leaf in leaves:
        leaf = np.asarray(leaf)
        assert np.all(np.isfinite(leaf)), jax.tree_util.keystr(path)
        assert np.abs(leaf).max() > 0, f"no gradient reaches {jax.tree_util.keystr(path)}"


def test_init_is_a_function_of_the_key(net):
    init, own = net["init"], net["own"]
    a, b = init(jax.random.PRNGKey(0), own), init(jax.random.PRNGKey(3), own)
    la, lb, l0 = (jax.tree_util.tree_leaves(x) for x in (a, b, net["params"]))
    assert all(np.array_equal(x, y) for x, y in zip(la, l0))  # same key, same parameters
    assert any(not np.array_equal(x, y) for x, y in zip(la, lb))  # another key, others
    o0, o3 = (np.asarray(net["fwd_one"](p, own)) for p in (a, b))
    assert not np.allclose(o0, o3, atol=1e-3)


def test_augment_rotates_about_up_axis_and_scales(net):
    cfg = net["cfg"]
    one = {k: v[0] for k, v in net["batch"].items()}
    aug = jax.jit(K.augment, static_argnums=2)
    rigid = cfg.replace(scale_min=1.0, scale_max=1.0)
    a = aug(one, jax.random.PRNGKey(2), rigid)
    for k in ("xyz", "points_1", "points_2"):
        x, y = np.asarray(one[k]), np.asarray(a[k])
        np.testing.assert_allclose(y[:, 1], x[:, 1], atol=1e-5)  # y-up: vertical unchanged
        np.testing.assert_allclose(np.linalg.norm(y[:, [0, 2]], axis=1), np.linalg.norm(x[:, [0, 2]], axis=1), atol=1e-5)
        assert np.abs(y - x).max() > 1e-2
    # the same rotation at every level: cross-level distances preserved
    d0 = np.linalg.norm(np.asarray(one["xyz"])[:20, None] - np.asarray(one["points_1"])[None, :20], axis=-1)
    d1 = np.linalg.norm(np.asarray(a["xyz"])[:20, None] - np.asarray(a["points_1"])[None, :20], axis=-1)
    np.testing.assert_allclose(d0, d1, atol=1e-5)
    for k in one:
        if not k.startswith(("xyz", "points_")):
            np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(one[k]))
    # scaling: per-axis factors within the range; pure in the key
    s1, s2 = aug(one, jax.random.PRNGKey(4), cfg), aug(one, jax.random.PRNGKey(4), cfg)
    np.testing.assert_array_equal(np.asarray(s1["xyz"]), np.asarray(s2["xyz"]))
    x, y = np.asarray(one["xyz"]), np.asarray(s1["xyz"])
    ratio = np.abs(y[:, 1]).sum() / np.abs(x[:, 1]).sum()
    assert 0.9 - 1e-4 <= ratio <= 1.1 + 1e-4
    r = np.linalg.norm(y, axis=1) / np.maximum(np.linalg.norm(x, axis=1), 1e-9)
    assert r.min() >= 0.9 - 1e-4 and r.max() <= 1.1 + 1e-4


# --------------------------------------------------------------------------- configurations


def _expected_params(cfg):
    """GeomFmaps' KPConv segmentation architecture, counted by hand."""
    K_, F, L = cfg.num_kernel_points, cfg.first_features, cfg.num_levels
    norm = 2  # scale + bias per channel

    def unary(i, o):
        return i * o + norm * o

    def kp(i, o):
        return K_ * i * o + norm * o

    def resnetb(i, o):
        m = o // 4
        return unary(i, m) + kp(m, m) + unary(m, o) + (unary(i, o) if i != o else 0)

    n, c = kp(cfg.in_dim, F), F
    widths = []
    for l in range(L):
        if l > 0:
            n += resnetb(c, F * 2**l)
            c = F * 2**l
        for _ in range(cfg.resnet_blocks):
            n += resnetb(c, F * 2 ** (l + 1))
            c = F * 2 ** (l + 1)
        widths.append(c)
    for l in range(L - 2, -1, -1):
        o = cfg.out_dim if l == 0 else F * 2**l
        n += unary(c + widths[l], o)
        c = o
    return n


@pytest.mark.parametrize("name", ["PAPER", "CPU"])
def test_named_configs_build_the_geomfmaps_architecture(name):
    cfg = getattr(K, name)
    assert hash(cfg) == hash(K.KPConvConfig(**{f: getattr(cfg, f) for f in cfg.__dataclass_fields__}))
    assert len(cfg.neighbor_limits) == cfg.num_levels and len(cfg.pool_limits) == cfg.num_levels - 1
    mesh = _ellipsoid()
    inp = K.pad(K.preprocess(mesh, None, cfg), K.sizes(K.preprocess(mesh, None, cfg)))
    shapes = jax.eval_shape(K.Backbone(cfg).init, jax.random.PRNGKey(0), {k: jnp.asarray(v) for k, v in inp.items()})
    assert K.count_params(shapes) == _expected_params(cfg)
    out = jax.eval_shape(K.Backbone(cfg).apply, shapes, {k: jnp.asarray(v) for k, v in inp.items()})
    assert out.shape == (len(inp["xyz"]), cfg.out_dim)


def test_paper_config_is_geomfmaps_size():
    c = K.PAPER
    assert (c.first_subsampling_dl, c.num_levels, c.first_features, c.out_dim, c.num_kernel_points) == (
        0.03, 5, 128, 128, 15)
    assert _expected_params(K.CPU) < _expected_params(K.PAPER) / 10
    assert get_backbone("kpconv") is K


def test_config_validation():
    with pytest.raises(Exception):
        K.KPConvConfig(num_levels=3, neighbor_limits=(10, 10))
    with pytest.raises(Exception):
        K.KPConvConfig(norm="batch")


# --------------------------------------------------------------------------- real data


@pytest.mark.realdata
def test_faust_pyramid_and_calibrated_limits(faust_root):
    from dfmjax.mesh import load_mesh

    meshes = [load_mesh(os.path.join(faust_root, "vtx_5k", f"tr_reg_{i:03d}.off")) for i in (0, 40)]
    inp = K.preprocess(meshes[0], None, K.PAPER)
    s = K.sizes(inp)
    assert 1000 < s["p"] < 1700 and s["n"] == meshes[0].n_vertices
    assert [s[f"h{l}"] for l in range(5)] == list(K.PAPER.neighbor_limits)
    assert len(np.unique(inp["vertex_to_point"])) >= 0.98 * s["p"]  # (almost) every point serves some vertex
    cal = K.calibrate(meshes, K.PAPER)
    for a, b in zip(cal.neighbor_limits + cal.pool_limits, K.PAPER.neighbor_limits + K.PAPER.pool_limits):
        assert abs(a - b) <= max(3, 0.15 * b)  # the baked-in FAUST_r limits come from this rule
