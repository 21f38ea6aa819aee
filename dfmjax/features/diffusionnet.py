"""DiffusionNet backbone (Sharp, Attaiki, Crane, Ovsjanikov, TOG 2022) in Flax.

Implements the backbone interface of :mod:`dfmjax.features`. Feature points
are the mesh vertices themselves (``vertex_idx = vertex_to_point = arange(n)``).

Network (per shape, ``P`` padded vertices, ``C`` = ``cfg.width``)::

    x  = Dense(C)(input features)                      # xyz and/or WKS
    repeat n_blocks:
        xd = Phi diag(exp(-mu t_c)) Phi^T M x          # learned time t_c per channel
        g  = (Gx xd, Gy xd)                            # tangent gradients (complex)
        gf = tanh(Re(conj(g) * (A g)))                 # A = A_re + i A_im, learned
        x  = x + MLP([x, xd, gf])                      # per-vertex MLP, residual
    out = Dense(D)(x) * mask

The imaginary part ``A_im`` of the gradient rotation yields terms
``g_c x g_d . N`` that change sign under a reflection: it is what makes the
features orientation-aware even from intrinsic (WKS) input. Spectral diffusion
alone is intrinsic and cannot tell left from right.

Padded inputs of one shape (``P`` vertices, ``E`` gradient entries, ``k`` eigenpairs):

=================== ============== =========================================
key                 shape, dtype   meaning
=================== ============== =========================================
``xyz``             (P, 3) f32     positions, unit total area, centred
``mass``            (P,) f32       lumped vertex areas (0 on padding)
``evals``           (k,) f32       Laplace-Beltrami eigenvalues (unit area)
``evecs``           (P, k) f32     mass-orthonormal eigenvectors (0 on padding)
``grad_evecs_x/y`` (P, k) f32     G_x Phi, G_y Phi ("spectral" gradient mode)
``grad_rows``       (E,) i32       gradient operator COO: output vertex ("sparse" mode)
``grad_cols``       (E,) i32       gradient operator COO: input vertex
``grad_x/grad_y``   (E,) f32       X / Y components (0 on padding)
``wks``             (P, n_wks) f32 only when ``cfg.input`` uses WKS
``vertex_idx``      (P,) i32       arange (0 on padding)
``vertex_to_point`` (N,) i32       arange
``mask``            (P,) f32       1 on real vertices
=================== ============== =========================================
"""

from __future__ import annotations

import dataclasses
import sys
from typing import Dict

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from dfmjax.cache import cached_arrays, content_key
from dfmjax.descriptors import wks_from_eig
from dfmjax.errors import DfmError
from dfmjax.features import register_backbone
from dfmjax.features.operators import gradient_matrices, mesh_operators, pointcloud_operators
from dfmjax.mesh import Mesh, normalize_area
from dfmjax.spectral import arpack_start, laplacian_basis

__all__ = [
    "DiffusionNetConfig",
    "CPU_CONFIG",
    "CPU_LARGE_CONFIG",
    "FULL_CONFIG",
    "preprocess",
    "preprocess_points",
    "sizes",
    "pad",
    "Backbone",
    "augment",
    "input_features",
]


@dataclasses.dataclass(frozen=True)
class DiffusionNetConfig:
    """DiffusionNet hyper-parameters.

    Attributes:
      width: channels ``C`` inside the blocks.
      n_blocks: number of diffusion blocks.
      out_dim: descriptor channels ``D``.
      k_eig: eigenpairs used for spectral diffusion (on the unit-area shape).
      input: ``"xyz"``, ``"wks"`` or ``"xyz+wks"``.
      n_wks: WKS channels when ``input`` uses WKS.
      mlp_depth: hidden layers of each block's MLP (DiffusionNet uses 2).
      dropout: dropout rate inside the MLPs (0 disables; needs a ``"dropout"``
        rng and ``train=True``).
      gradient_features: use the spatial gradient features.
      gradient_rotations: learn ``A_im`` (orientation-aware). ``False`` gives
        a reflection-blind network (only for ablations/tests).
      t_init: ``(t_min, t_max)``: initial diffusion times, log-spaced over channels.
      up_axis: vertical axis for augmentation (FAUST_r: 1 = y).
      aug_rotate: random rotation about ``up_axis`` in :func:`augment`.
      aug_so3: random rotation uniform over SO(3) instead (for xyz input on shapes
        that may come in any orientation); overrides ``aug_rotate``.
      aug_scale: anisotropic scaling by factors in ``[1 - s, 1 + s]`` per axis.
      gradient_mode: how the gradient of the diffused features is applied.
        ``"spectral"`` (default, fastest on CPU): the diffused features lie in
        the span of the eigenvectors, so ``G (Phi c) = (G Phi) c`` with the
        precomputed dense ``(P, k)`` matrices ``G_x Phi, G_y Phi``
        (inputs ``grad_evecs_x/y``): two dense products, no scatter.
        ``"sparse"``: the COO operator applied with ``segment_sum`` (inputs
        ``grad_rows/cols/x/y``). Both give the same result (tested).
      point_cloud: ignore faces; use a kNN gradient and the robust Laplacian.
      k_nn: neighbours for the point-cloud mode.
    """

    width: int = 128
    n_blocks: int = 4
    out_dim: int = 128
    k_eig: int = 128
    input: str = "xyz"
    n_wks: int = 32
    mlp_depth: int = 2
    dropout: float = 0.0
    gradient_features: bool = True
    gradient_rotations: bool = True
    t_init: tuple = (1e-4, 1e-1)
    up_axis: int = 1
    aug_rotate: bool = True
    aug_so3: bool = False
    aug_scale: float = 0.1
    gradient_mode: str = "spectral"
    point_cloud: bool = False
    k_nn: int = 30

    def __post_init__(self):
        if self.gradient_mode not in ("spectral", "sparse"):
            raise DfmError(f"DiffusionNetConfig.gradient_mode must be 'spectral' or 'sparse', got {self.gradient_mode!r}")
        if self.input not in ("xyz", "wks", "xyz+wks"):
            raise DfmError(f"DiffusionNetConfig.input must be 'xyz', 'wks' or 'xyz+wks', got {self.input!r}")
        if self.up_axis not in (0, 1, 2):
            raise DfmError(f"DiffusionNetConfig.up_axis must be 0, 1 or 2, got {self.up_axis!r}")

    @property
    def in_dim(self) -> int:
        return {"xyz": 3, "wks": self.n_wks, "xyz+wks": 3 + self.n_wks}[self.input]


# Chosen with benchmarks/bench_backbones.py on the shared 2-core CPU: about 33 ms
# forward+backward per 5k-vertex FAUST_r shape (quiet machine); CPU_LARGE_CONFIG
# costs about 2-2.5x that.
CPU_CONFIG = DiffusionNetConfig(width=48, n_blocks=3, out_dim=128, k_eig=64, mlp_depth=1)
CPU_LARGE_CONFIG = DiffusionNetConfig(width=64, n_blocks=4, out_dim=128, k_eig=128, mlp_depth=1)
# The published DiffusionNet size for correspondence (GPU-scale).
FULL_CONFIG = DiffusionNetConfig(width=128, n_blocks=4, out_dim=128, k_eig=128, mlp_depth=2)


# ----------------------------------------------------------------------------- preprocessing


def _assemble(xyz, mass, evals, evecs, op, wks, cfg) -> Dict[str, np.ndarray]:
    n = len(xyz)
    out = {
        "xyz": np.asarray(xyz, np.float32),
        "mass": np.asarray(mass, np.float32),
        "evals": np.asarray(evals, np.float32),
        "evecs": np.asarray(evecs, np.float32),
        "vertex_idx": np.arange(n, dtype=np.int32),
        "vertex_to_point": np.arange(n, dtype=np.int32),
    }
    if cfg.gradient_mode == "sparse":
        out["grad_rows"] = np.asarray(op["rows"], np.int32)
        out["grad_cols"] = np.asarray(op["cols"], np.int32)
        out["grad_x"] = np.asarray(op["gx"], np.float32)
        out["grad_y"] = np.asarray(op["gy"], np.float32)
    else:
        gxm, gym = gradient_matrices(op, n)
        ev = np.asarray(evecs, np.float64)
        out["grad_evecs_x"] = np.asarray(gxm @ ev, np.float32)
        out["grad_evecs_y"] = np.asarray(gym @ ev, np.float32)
    if wks is not None:
        out["wks"] = np.asarray(wks, np.float32)
    return out


def _wks_of(evals, evecs, cfg):
    return wks_from_eig(evals, evecs, cfg.n_wks)


def preprocess(mesh: Mesh, basis=None, cfg: DiffusionNetConfig = CPU_CONFIG) -> Dict[str, np.ndarray]:
    """Unpadded DiffusionNet inputs of one mesh (numpy; the parts are cached on disk).

    The mesh is scaled to unit total area and centred (``xyz``, and the gradient
    operator, which only sees edge vectors and normals). The eigenbasis is the caller's:
    ``basis`` (the functional-map basis of the same mesh, at any scale and
    translation, with at least ``cfg.k_eig`` pairs) is brought to unit area (eigenvalues
    times the area, eigenvectors times its square root, mass divided by it; the Laplacian
    does not see translations) and its first ``k_eig`` pairs are used as they are, so a
    shape is eigen-decomposed once and the network diffuses with the very eigenvectors
    the maps are expressed in. Without a (large enough) basis, one is computed here on
    the normalised mesh.

    Returns:
      the dict documented in the module docstring, without padding or mask.
    """
    if basis is not None and basis.evecs.shape[0] != mesh.n_vertices:
        raise DfmError(f"{mesh.name}: basis has {basis.evecs.shape[0]} rows, mesh has {mesh.n_vertices} vertices")
    if cfg.point_cloud:
        return preprocess_points(mesh.vertices, cfg)
    m = normalize_area(mesh)
    if basis is not None and basis.k >= cfg.k_eig:
        area = float(np.sum(basis.mass))
        evals = np.asarray(basis.evals[: cfg.k_eig]) * area
        evecs = np.asarray(basis.evecs[:, : cfg.k_eig]) * np.sqrt(area)
        mass = np.asarray(basis.mass) / area
    else:
        b = laplacian_basis(m, cfg.k_eig)
        evals, evecs, mass = b.evals, b.evecs, b.mass
    op = mesh_operators(m)
    wks = _wks_of(evals, evecs, cfg) if "wks" in cfg.input else None
    return _assemble(m.vertices, mass, evals, evecs, op, wks, cfg)


def preprocess_points(points: np.ndarray, cfg: DiffusionNetConfig = CPU_CONFIG) -> Dict[str, np.ndarray]:
    """Inputs for a point cloud ``(n, 3)``: robust Laplacian, PCA frames, kNN gradient (cached).

    Points are scaled so that the robust Laplacian's total mass is 1, and centred.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    p = np.asarray(points, dtype=np.float64)
    ops0 = pointcloud_operators(p, cfg.k_nn)
    s = 1.0 / np.sqrt(ops0["mass"].sum())
    w = ops0["mass"]
    p = (p - (w[:, None] * p).sum(0) / w.sum()) * s
    ops = pointcloud_operators(p, cfg.k_nn)
    n = len(p)

    def eig():
        L = sp.coo_matrix((ops["L_vals"], (ops["L_rows"], ops["L_cols"])), shape=(n, n)).tocsr()
        mass = ops["mass"]
        k = min(cfg.k_eig, n - 2)
        evals, evecs = sla.eigsh(L, k=k, M=sp.diags(mass), sigma=-1e-2, which="LM", tol=1e-10, v0=arpack_start(n))
        order = np.argsort(evals)
        evals, evecs = np.maximum(evals[order], 0.0), evecs[:, order]
        evecs = evecs / np.sqrt(np.einsum("ij,i,ij->j", evecs, mass, evecs))
        return {"evals": evals, "evecs": evecs}

    e = cached_arrays("dn_pc_basis", content_key(p, k=int(cfg.k_eig), knn=int(cfg.k_nn), v=2), eig)
    wks = _wks_of(e["evals"], e["evecs"], cfg) if "wks" in cfg.input else None
    return _assemble(p, ops["mass"], e["evals"], e["evecs"], ops, wks, cfg)


def sizes(inputs: Dict[str, np.ndarray]) -> Dict[str, int]:
    """Padded-axis sizes: ``{"p": vertices}`` (and ``"e"``: gradient entries in ``"sparse"`` mode)."""
    out = {"p": int(inputs["xyz"].shape[0])}
    if "grad_rows" in inputs:
        out["e"] = int(inputs["grad_rows"].shape[0])
    return out


def pad(inputs: Dict[str, np.ndarray], sizes: Dict[str, int]) -> Dict[str, np.ndarray]:
    """Zero-pad one shape's inputs to ``sizes`` and add ``mask (P,) float32``.

    Padded vertices have zero mass, zero eigenvector rows and no gradient
    entries; padded gradient entries point at vertex 0 with value 0. So padded
    rows never influence real rows. ``vertex_to_point`` (length = number of mesh
    vertices) is left unpadded.
    """
    own = globals()["sizes"](inputs)
    if any(int(sizes[k]) < v for k, v in own.items()):
        raise DfmError(f"pad: sizes {sizes} smaller than the inputs' {own}")
    n, P = own["p"], int(sizes["p"])
    out = {}
    for k, a in inputs.items():
        if k == "vertex_to_point" or k == "evals":
            out[k] = a
        elif k in ("grad_rows", "grad_cols"):
            # padded entries (value 0) point at the last row: keeps rows sorted
            out[k] = np.pad(a, (0, int(sizes["e"]) - own["e"]), constant_values=P - 1)
        elif k in ("grad_x", "grad_y"):
            out[k] = np.pad(a, (0, int(sizes["e"]) - own["e"]))
        else:
            out[k] = np.pad(a, [(0, P - n)] + [(0, 0)] * (a.ndim - 1))
    mask = np.zeros(P, np.float32)
    mask[:n] = 1.0
    out["mask"] = mask
    return out


# ----------------------------------------------------------------------------- network


def input_features(inputs: Dict[str, jax.Array], cfg: DiffusionNetConfig) -> jax.Array:
    """The per-vertex input channels ``(P, cfg.in_dim)`` selected by ``cfg.input``."""
    parts = []
    if "xyz" in cfg.input:
        parts.append(inputs["xyz"])
    if "wks" in cfg.input:
        parts.append(inputs["wks"])
    return jnp.concatenate(parts, axis=-1).astype(jnp.float32)


def _log_time_init(t_min, t_max):
    def init(key, shape, dtype=jnp.float32):
        del key
        return jnp.linspace(jnp.log(t_min), jnp.log(t_max), shape[0], dtype=dtype)

    return init


def spatial_gradient(x: jax.Array, inputs: Dict[str, jax.Array]):
    """Tangent gradients ``(Gx x, Gy x)``, each ``(P, C)``, of per-vertex features ``x (P, C)``.

    Applies the padded COO operator (``grad_rows`` sorted) with
    ``jax.ops.segment_sum``; never forms a dense ``P x P`` matrix.
    """
    P = x.shape[0]
    rows = inputs["grad_rows"]
    xc = x[inputs["grad_cols"]]  # (E, C)
    gx = jax.ops.segment_sum(inputs["grad_x"][:, None] * xc, rows, num_segments=P, indices_are_sorted=True)
    gy = jax.ops.segment_sum(inputs["grad_y"][:, None] * xc, rows, num_segments=P, indices_are_sorted=True)
    return gx, gy


class DiffusionBlock(nn.Module):
    """One DiffusionNet block on ``(P, C)`` features (residual)."""

    cfg: DiffusionNetConfig

    @nn.compact
    def __call__(self, x, inputs, train: bool = False):
        cfg = self.cfg
        C = x.shape[-1]
        P = x.shape[0]
        # Spectral diffusion with a learned time per channel.
        log_t = self.param("log_time", _log_time_init(*cfg.t_init), (C,))
        t = jnp.exp(log_t)
        evecs, mass, evals = inputs["evecs"], inputs["mass"], inputs["evals"]
        spec = evecs.T @ (mass[:, None] * x)  # (k, C)
        coef = jnp.exp(-evals[:, None] * t[None, :]) * spec  # (k, C)
        xd = evecs @ coef  # (P, C)
        feats = [x, xd]
        if cfg.gradient_features:
            if cfg.gradient_mode == "spectral":
                gx, gy = inputs["grad_evecs_x"] @ coef, inputs["grad_evecs_y"] @ coef
            else:
                gx, gy = spatial_gradient(xd, inputs)
            a_re = nn.Dense(C, use_bias=False, name="grad_re")
            dots = gx * a_re(gx) + gy * a_re(gy)
            if cfg.gradient_rotations:
                a_im = nn.Dense(C, use_bias=False, name="grad_im")
                dots = dots + gy * a_im(gx) - gx * a_im(gy)
            feats.append(jnp.tanh(dots))
        h = jnp.concatenate(feats, axis=-1)
        for i in range(cfg.mlp_depth):
            h = nn.relu(nn.Dense(C, name=f"mlp_{i}")(h))
            if cfg.dropout > 0:
                h = nn.Dropout(cfg.dropout, deterministic=not train)(h)
        h = nn.Dense(C, name=f"mlp_{cfg.mlp_depth}")(h)
        return x + h


class Backbone(nn.Module):
    """DiffusionNet over ONE shape's padded inputs -> ``(P, out_dim) float32``, zero on padded rows."""

    cfg: DiffusionNetConfig = CPU_CONFIG

    @nn.compact
    def __call__(self, inputs: Dict[str, jax.Array], train: bool = False) -> jax.Array:
        cfg = self.cfg
        mask = inputs["mask"].astype(jnp.float32)[:, None]
        x = nn.Dense(cfg.width, name="first")(input_features(inputs, cfg)) * mask
        for b in range(cfg.n_blocks):
            x = DiffusionBlock(cfg, name=f"block_{b}")(x, inputs, train) * mask
        return nn.Dense(cfg.out_dim, name="last")(x) * mask


# ----------------------------------------------------------------------------- augmentation


def random_rotation(key: jax.Array) -> jax.Array:
    """A ``(3, 3) float32`` rotation drawn uniformly (Haar measure) from SO(3).

    From a uniformly random unit quaternion (four Gaussians, normalised)."""
    q = jax.random.normal(key, (4,))
    q = q / jnp.linalg.norm(q)
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ], dtype=jnp.float32)


def augment(inputs: Dict[str, jax.Array], key: jax.Array, cfg: DiffusionNetConfig = CPU_CONFIG):
    """Random rotation (about ``cfg.up_axis``, or over SO(3) with ``cfg.aug_so3``) and
    anisotropic scaling of ``xyz`` (pure, jit-able).

    Only ``xyz`` changes: the gradient operator is expressed in per-vertex
    tangent frames, which rotate with the shape, so it is unchanged by the
    rotation; the small scaling's effect on the intrinsic operators is ignored
    (as in DiffusionNet's own training). WKS input is intrinsic and unchanged.
    """
    k1, k2 = jax.random.split(key)
    xyz = inputs["xyz"]
    if cfg.aug_so3:
        xyz = xyz @ random_rotation(k1).astype(xyz.dtype).T
    elif cfg.aug_rotate:
        th = jax.random.uniform(k1, (), minval=0.0, maxval=2 * jnp.pi)
        c, s = jnp.cos(th), jnp.sin(th)
        a, b = [ax for ax in range(3) if ax != cfg.up_axis]
        R = jnp.eye(3, dtype=xyz.dtype)
        R = R.at[a, a].set(c).at[a, b].set(-s).at[b, a].set(s).at[b, b].set(c)
        xyz = xyz @ R.T
    if cfg.aug_scale > 0:
        sc = jax.random.uniform(k2, (3,), minval=1.0 - cfg.aug_scale, maxval=1.0 + cfg.aug_scale)
        xyz = xyz * sc[None, :].astype(xyz.dtype)
    return {**inputs, "xyz": xyz}


register_backbone("diffusionnet", sys.modules[__name__], DiffusionNetConfig,
                  {"cpu": CPU_CONFIG, "cpu_large": CPU_LARGE_CONFIG, "full": FULL_CONFIG})
