"""DiffusionNet backbone and its operators: small synthetic shapes, plus two FAUST_r checks."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dfmjax.features import diffusionnet as dn
from dfmjax.features import get_backbone
from dfmjax.features.operators import gradient_matrices, gradient_operator, mesh_edges, mesh_operators, tangent_frames
from dfmjax.mesh import Mesh, load_mesh, vertex_normals

pytestmark = pytest.mark.timeout(300)

SMALL = dn.DiffusionNetConfig(width=8, n_blocks=2, out_dim=5, k_eig=16, mlp_depth=1)


def _blob(subdiv=2, seed=0) -> Mesh:
    """An irregular closed surface (deformed icosphere): no symmetry, simple spectrum."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=subdiv)
    v = np.asarray(s.vertices) * np.array([1.0, 1.7, 0.6])
    v = v + 0.15 * np.sin(2.0 * v[:, [1, 2, 0]] + 0.3) + 0.05 * np.random.default_rng(seed).standard_normal(v.shape)
    return Mesh(v, np.asarray(s.faces), "blob")


def _grid(n=9) -> Mesh:
    """A flat, irregularly sampled square in the z = 0 plane (counter-clockwise faces: normal +z)."""
    rng = np.random.default_rng(1)
    xs, ys = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], 1)
    inner = (v[:, 0] > 0) & (v[:, 0] < 1) & (v[:, 1] > 0) & (v[:, 1] < 1)
    v[inner, :2] += 0.2 / n * rng.standard_normal((inner.sum(), 2))
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            f += [[a, b, d], [a, d, c]]
    return Mesh(v, np.array(f), "grid")


def _jnp(d):
    return {k: jnp.asarray(v) for k, v in d.items()}


@pytest.fixture(scope="module")
def blob():
    return _blob()


@pytest.fixture(scope="module")
def small_net(blob):
    """Inputs of the blob padded by 7 rows, initialised params and the jit-compiled apply."""
    inp = dn.preprocess(blob, None, SMALL)
    s = dn.sizes(inp)
    x = _jnp(dn.pad(inp, {"p": s["p"] + 7}))
    net = dn.Backbone(SMALL)
    params = net.init(jax.random.PRNGKey(0), x)
    return inp, x, params, jax.jit(net.apply)


# ----------------------------------------------------------------------------- operators


def test_tangent_frames_orthonormal_right_handed():
    nrm = np.random.default_rng(0).standard_normal((50, 3))
    nrm[0] = [1.0, 0, 0]  # the fallback axis
    fr = tangent_frames(nrm)
    eye = np.einsum("nij,nkj->nik", fr, fr)
    np.testing.assert_allclose(eye, np.broadcast_to(np.eye(3), eye.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(fr), 1.0, atol=1e-12)
    np.testing.assert_allclose(fr[:, 2], nrm / np.linalg.norm(nrm, axis=1, keepdims=True), atol=1e-12)


def test_gradient_exact_on_linear_functions_of_a_plane():
    m = _grid()
    fr = tangent_frames(vertex_normals(m))
    assert np.allclose(fr[:, 2], [0, 0, 1])
    op = gradient_operator(m.vertices, mesh_edges(m.faces, m.n_vertices), fr, reg=1e-10)
    gx, gy = gradient_matrices(op, m.n_vertices)
    a = np.array([0.7, -1.3, 5.0])  # the z component is normal to the plane: invisible
    f = m.vertices @ a + 2.0
    # expected: a expressed in each vertex's frame
    np.testing.assert_allclose(gx @ f, fr[:, 0] @ a, atol=1e-5)  # float32 operator
    np.testing.assert_allclose(gy @ f, fr[:, 1] @ a, atol=1e-5)
    assert np.all(np.diff(op["rows"]) >= 0)
    np.testing.assert_allclose(gx @ np.ones(m.n_vertices), 0, atol=1e-5)


def test_gradient_approximate_on_curved_surface(blob):
    op = mesh_operators(blob, use_cache=False)
    gx, gy = gradient_matrices(op, blob.n_vertices)
    fr = op["frames"]
    a = np.array([0.3, 1.0, -0.5])
    f = blob.vertices @ a
    err = np.hypot(gx @ f - fr[:, 0] @ a, gy @ f - fr[:, 1] @ a)
    ref = np.hypot(fr[:, 0] @ a, fr[:, 1] @ a)
    assert np.median(err / np.linalg.norm(a)) < 0.1, np.median(err)
    assert np.median(err) < 0.2 * np.median(ref)


# ----------------------------------------------------------------------------- preprocessing


def test_preprocess_contents(blob):
    inp = dn.preprocess(blob, None, SMALL)
    n = blob.n_vertices
    assert inp["xyz"].shape == (n, 3) and inp["xyz"].dtype == np.float32
    np.testing.assert_array_equal(inp["vertex_idx"], np.arange(n))
    np.testing.assert_array_equal(inp["vertex_to_point"], np.arange(n))
    assert abs(inp["mass"].sum() - 1.0) < 1e-5  # unit total area
    np.testing.assert_allclose((inp["mass"][:, None] * inp["xyz"]).sum(0), 0, atol=1e-6)  # centred
    assert inp["evecs"].shape == (n, SMALL.k_eig) and inp["grad_evecs_x"].shape == (n, SMALL.k_eig)
    gram = inp["evecs"].T @ (inp["mass"][:, None] * inp["evecs"])
    np.testing.assert_allclose(gram, np.eye(SMALL.k_eig), atol=1e-4)
    assert get_backbone("diffusionnet") is dn


def test_pad_rejects_smaller_sizes(blob):
    inp = dn.preprocess(blob, None, SMALL)
    with pytest.raises(Exception, match="smaller"):
        dn.pad(inp, {"p": blob.n_vertices - 1})


def test_config_validation():
    with pytest.raises(Exception, match="input"):
        dn.DiffusionNetConfig(input="rgb")


# ----------------------------------------------------------------------------- network


def test_output_shape_and_zero_padding(small_net, blob):
    inp, x, params, apply = small_net
    y = np.asarray(apply(params, x))
    n = blob.n_vertices
    assert y.shape == (n + 7, SMALL.out_dim) and y.dtype == np.float32
    assert np.all(np.isfinite(y))
    np.testing.assert_array_equal(y[n:], 0)
    assert np.abs(y[:n]).max() > 1e-3


def test_padding_invariance(small_net, blob):
    inp, x, params, apply = small_net
    n = blob.n_vertices
    y_pad = np.asarray(apply(params, x))[:n]
    y_tight = np.asarray(jax.jit(dn.Backbone(SMALL).apply)(params, _jnp(dn.pad(inp, dn.sizes(inp)))))
    np.testing.assert_allclose(y_pad, y_tight, rtol=1e-4, atol=1e-5)
    # garbage in the padded rows of the per-vertex inputs changes nothing
    x2 = dict(x)
    x2["xyz"] = x["xyz"].at[n:].set(37.0)
    np.testing.assert_allclose(np.asarray(apply(params, x2))[:n], y_pad, rtol=1e-5, atol=1e-6)


def test_sparse_and_spectral_gradient_modes_agree(small_net, blob):
    inp, x, params, apply = small_net
    cfg = dataclasses.replace(SMALL, gradient_mode="sparse")
    sp_in = dn.preprocess(blob, None, cfg)
    s = dn.sizes(sp_in)
    xs = _jnp(dn.pad(sp_in, {"p": s["p"] + 7, "e": s["e"] + 11}))
    y_sparse = np.asarray(jax.jit(dn.Backbone(cfg).apply)(params, xs))
    np.testing.assert_allclose(y_sparse, np.asarray(apply(params, x)), rtol=1e-3, atol=1e-4)


def test_vertex_order_invariance(small_net, blob):
    inp, x, params, apply = small_net
    n = blob.n_vertices
    perm = np.random.default_rng(3).permutation(n)  # new vertex i is old vertex perm[i]
    inv = np.argsort(perm)
    m2 = Mesh(blob.vertices[perm], inv[blob.faces][np.random.default_rng(4).permutation(blob.n_faces)], "blob_perm")
    inp2 = dn.preprocess(m2, None, SMALL)
    y1 = np.asarray(apply(params, x))[:n]
    y2 = np.asarray(apply(params, _jnp(dn.pad(inp2, {"p": n + 7}))))[:n]
    scale = np.abs(y1).max()
    np.testing.assert_allclose(y2[inv], y1, atol=2e-3 * scale)


def test_gradients_reach_every_parameter(small_net):
    inp, x, params, apply = small_net
    net = dn.Backbone(SMALL)
    w = jax.random.normal(jax.random.PRNGKey(5), (x["xyz"].shape[0], SMALL.out_dim))
    g = jax.jit(jax.grad(lambda p: jnp.sum(w * net.apply(p, x))))(params)
    flat = jax.tree_util.tree_flatten_with_path(g)[0]
    assert len(flat) == len(jax.tree_util.tree_leaves(params))
    for path, leaf in flat:
        leaf = np.asarray(leaf)
        assert np.all(np.isfinite(leaf)), path
        assert np.abs(leaf).max() > 0, f"no gradient reaches {jax.tree_util.keystr(path)}"
    names = {jax.tree_util.keystr(p) for p, _ in flat}
    assert any("log_time" in s for s in names) and any("grad_im" in s for s in names)


def test_dropout_needs_train_flag(blob):
    cfg = dataclasses.replace(SMALL, dropout=0.5)
    inp = dn.preprocess(blob, None, cfg)
    x = _jnp(dn.pad(inp, dn.sizes(inp)))
    net = dn.Backbone(cfg)
    p = net.init(jax.random.PRNGKey(0), x)
    y0 = net.apply(p, x)
    np.testing.assert_array_equal(np.asarray(net.apply(p, x)), np.asarray(y0))  # deterministic at eval
    y1 = net.apply(p, x, train=True, rngs={"dropout": jax.random.PRNGKey(1)})
    assert np.abs(np.asarray(y1) - np.asarray(y0)).max() > 1e-4


def test_augment_rotates_about_up_axis_and_scales(small_net):
    _, x, _, _ = small_net
    cfg_r = dataclasses.replace(SMALL, aug_scale=0.0)
    a = dn.augment(x, jax.random.PRNGKey(0), cfg_r)
    xyz, new = np.asarray(x["xyz"]), np.asarray(a["xyz"])
    np.testing.assert_allclose(new[:, 1], xyz[:, 1], atol=1e-6)  # y is up
    np.testing.assert_allclose(np.hypot(new[:, 0], new[:, 2]), np.hypot(xyz[:, 0], xyz[:, 2]), atol=1e-5)
    assert np.abs(new - xyz).max() > 1e-2
    b = np.asarray(dn.augment(x, jax.random.PRNGKey(0), SMALL)["xyz"])
    bj = np.asarray(jax.jit(lambda k: dn.augment(x, k, SMALL))(jax.random.PRNGKey(0))["xyz"])
    np.testing.assert_allclose(b, bj, atol=1e-6)  # same key, same result (jit or not)
    assert not np.allclose(b, np.asarray(dn.augment(x, jax.random.PRNGKey(1), SMALL)["xyz"]))
    cfg_s = dataclasses.replace(SMALL, aug_rotate=False, aug_scale=0.1)
    ratio = np.asarray(dn.augment(x, jax.random.PRNGKey(2), cfg_s)["xyz"])[: len(xyz) // 2] / xyz[: len(xyz) // 2]
    ratio = ratio[np.abs(xyz[: len(xyz) // 2]) > 1e-3].ravel()
    assert ratio.min() >= 0.9 - 1e-6 and ratio.max() <= 1.1 + 1e-6
    for k in x:
        if k != "xyz":
            assert a[k] is x[k]


def test_point_cloud_mode_runs(blob):
    cfg = dataclasses.replace(SMALL, point_cloud=True, k_nn=12)
    inp = dn.preprocess(blob, None, cfg)
    # unit mass up to the robust Laplacian's (scale-dependent) mollification
    assert abs(inp["mass"].sum() - 1.0) < 1e-2
    x = _jnp(dn.pad(inp, dn.sizes(inp)))
    net = dn.Backbone(cfg)
    y = np.asarray(net.apply(net.init(jax.random.PRNGKey(0), x), x))
    assert y.shape == (blob.n_vertices, SMALL.out_dim) and np.all(np.isfinite(y))


# ----------------------------------------------------------------------------- reflection (FAUST_r)


def _mirror(mesh: Mesh) -> Mesh:
    """x -> -x with the faces' winding reversed, so the normals stay outward."""
    return Mesh(mesh.vertices * np.array([-1.0, 1.0, 1.0]), mesh.faces[:, ::-1], mesh.name + "_mirror")


@pytest.mark.realdata
def test_reflection_distinguished_on_faust(faust_root):
    """What it shows, on tr_reg_080 with randomly initialised weights and WKS (intrinsic) input:

    1. Exactly: the mirror image of the shape (same triangles, x -> -x, outward
       normals) has the same Laplacian, WKS and gradient magnitudes, so the
       reflection-blind variant (no ``A_im``) gives the same descriptors on it
       (to float round-off), while the full network does not: its descriptors
       on the mirror differ by a sizeable fraction of their spread.
    2. With the ground-truth self-symmetry (``.vts`` paired with ``.sym.vts``):
       the mean descriptor distance between symmetric landmarks, relative to
       that between random landmark pairs, is larger with the orientation term
       than without it (F1 != F1 o sym is not forced by the architecture).
       The ratio never reaches 0 even for the blind network: the two sides of
       a posed, remeshed FAUST shape are only approximately isometric.
    """
    root = os.path.join(faust_root, "vtx_5k")
    m = load_mesh(os.path.join(root, "tr_reg_080.off"))
    vts = np.loadtxt(os.path.join(root, "corres", "tr_reg_080.vts"), dtype=np.int64) - 1
    sym = np.loadtxt(os.path.join(root, "corres", "tr_reg_080.sym.vts"), dtype=np.int64) - 1
    rnd = vts[np.random.default_rng(0).permutation(len(vts))]
    base = dn.DiffusionNetConfig(width=16, n_blocks=2, out_dim=16, k_eig=48, mlp_depth=1, input="wks", n_wks=16)
    res = {}
    x = _jnp(dn.pad(dn.preprocess(m, None, base), {"p": m.n_vertices}))  # same inputs for both variants
    xm = _jnp(dn.pad(dn.preprocess(_mirror(m), None, base), {"p": m.n_vertices}))
    for rot in (False, True):
        cfg = dataclasses.replace(base, gradient_rotations=rot)
        net = dn.Backbone(cfg)
        p = net.init(jax.random.PRNGKey(0), x)
        apply = jax.jit(net.apply)
        F, Fm = np.asarray(apply(p, x)), np.asarray(apply(p, xm))
        spread = np.linalg.norm(F - F.mean(0), axis=1).mean()
        res[rot] = {
            "mirror": np.linalg.norm(F - Fm, axis=1).mean() / spread,
            "sym_over_rand": np.linalg.norm(F[vts] - F[sym], axis=1).mean()
            / np.linalg.norm(F[vts] - F[rnd], axis=1).mean(),
        }
    print("reflection figures (rotations off/on):", res)
    assert res[False]["mirror"] < 1e-3, res
    assert res[True]["mirror"] > 0.1, res
    assert res[True]["sym_over_rand"] > 1.15 * res[False]["sym_over_rand"], res


def test_mirror_branch_is_feat1_on_the_mirror_image(blob):
    """``ModelConfig.branches="mirror"``: Feat2 on a shape equals Feat1 on its mirror image
    (reflected, faces re-wound so that it stays outward) at the same vertex, and differs
    from Feat1 on the shape itself (the network is orientation-aware)."""
    from dfmjax.batching import bank_from_meshes
    from dfmjax.model import ModelConfig, init_params, mirror_params, shape_features

    cfg = ModelConfig(backbone="diffusionnet", k=8, branches="mirror", backbone_cfg=(
        ("input", "wks"), ("width", 8), ("n_blocks", 2), ("out_dim", 5), ("k_eig", 16), ("mlp_depth", 1)))
    mirror = Mesh(blob.vertices * np.array([-1.0, 1.0, 1.0]), blob.faces[:, ::-1], "blob_mirror")
    bank = bank_from_meshes([blob, mirror], cfg, use_cache=False)
    np.testing.assert_array_equal(bank.records["vertex_idx"][0], bank.records["vertex_idx"][1])
    rec = [{k: jnp.asarray(v[i]) for k, v in bank.records.items()} for i in range(2)]
    params = init_params(jax.random.PRNGKey(0), cfg, rec[0])
    assert set(params) == {"feat1"}
    # larger rotations than at initialisation, so that orientation matters clearly
    params = {"feat1": jax.tree_util.tree_map(lambda a, b: a + 4.0 * (a - b), params["feat1"],
                                              mirror_params(params["feat1"]))}
    feats = jax.jit(lambda p, r: shape_features(p, cfg, r))
    f1, f2 = map(np.asarray, feats(params, rec[0]))
    g1, g2 = map(np.asarray, feats(params, rec[1]))
    scale = np.abs(f1).max()
    assert np.abs(f2 - g1).max() < 1e-4 * scale and np.abs(f1 - g2).max() < 1e-4 * scale
    assert np.abs(f1 - f2).max() > 1e-2 * scale


def test_mirror_branch_needs_an_orientation_aware_intrinsic_network():
    from dfmjax.errors import DfmError
    from dfmjax.model import ModelConfig

    with pytest.raises(DfmError, match="branches='mirror'.*intrinsic"):
        ModelConfig(backbone="diffusionnet", backbone_cfg=(("input", "xyz"),), branches="mirror")
    with pytest.raises(DfmError, match="branches='mirror'"):
        ModelConfig(backbone="diffusionnet", backbone_cfg=(("input", "wks"), ("gradient_rotations", False)),
                    branches="mirror")
    with pytest.raises(DfmError, match="unknown branches"):
        ModelConfig(branches="twins")
    assert "branches" not in ModelConfig().to_json()  # old configs stay byte-equal
    m = ModelConfig(backbone_cfg=(("input", "wks"),), branches="mirror")
    assert ModelConfig.from_json(m.to_json()) == m
