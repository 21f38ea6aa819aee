"""Tests of dfmjax.baselines: the axiomatic energy, its orientation term, the L-BFGS solve.

Everything runs on the exactly mirror-symmetric synthetic template (714 vertices),
whose identity and mirror maps are known exactly, with one small configuration
(k = 10) so that the L-BFGS solve compiles once.
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.optimize

from dfmjax import baselines as bl
from dfmjax.spectral import fmap_from_landmarks, laplacian_basis
from dfmjax.synthetic import generate_template

CFG = bl.AxiomaticConfig(k=10, n_descr=20, k_descr=40, k_refine=20, maxiter=500, tol=1e-7, quantum=256)


@pytest.fixture(scope="module")
def template():
    mesh, sym = generate_template(1)
    basis = laplacian_basis(mesh, 64, use_cache=False)
    ops = bl.shape_operators(mesh, basis, CFG, use_cache=False)
    n = mesh.n_vertices
    k = CFG.k
    C_id = fmap_from_landmarks(basis.evecs[:, :k], basis.evecs[:, :k], np.arange(n), np.arange(n))
    C_sym = fmap_from_landmarks(basis.evecs[:, :k], basis.evecs[:, :k], np.arange(n), sym)
    return dict(mesh=mesh, sym=sym, basis=basis, ops=ops, C_id=C_id, C_sym=C_sym)


def _energy_np(C, A, B, D1, D2, O1, O2, M, w):
    """Independent float64 numpy energy and gradient (gradient by hand)."""
    R = C @ A - B
    Rd = np.einsum("ij,qjk->qik", C, D1) - np.einsum("qij,jk->qik", D2, C)
    Ro = np.einsum("ij,qjk->qik", C, O1) - np.einsum("qij,jk->qik", O2, C)
    e = 0.5 * (w[0] * np.sum(R**2) + w[1] * np.sum(C**2 * M) + w[2] * np.sum(Rd**2) + w[3] * np.sum(Ro**2))

    def comm_grad(Rq, X1, X2):
        return np.einsum("qik,qjk->ij", Rq, X1) - np.einsum("qji,qjk->ik", X2, Rq)

    g = w[0] * R @ A.T + w[1] * C * M + w[2] * comm_grad(Rd, D1, D2) + w[3] * comm_grad(Ro, O1, O2)
    return e, g


def _args64(ops_src, ops_tgt, orientation, cfg=CFG):
    _, _, _, (mask, weights, c0) = bl._energy_args(ops_src, ops_tgt, orientation, cfg)
    s = -1.0 if orientation == "reversing" else 1.0
    return (ops_src.descr, ops_tgt.descr, ops_src.dcomm, ops_tgt.dcomm, ops_src.orient, s * ops_tgt.orient, mask, weights), c0


def test_operators_match_pyfm(template):
    """Our orientation / multiplication operators equal pyFM's (gradient + normal construction)."""
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    mesh, basis = template["mesh"], template["basis"]
    F = bl._normalised_wks(basis, CFG)
    tm = TriMesh(mesh.vertices, mesh.faces)
    tm.compute_operators()
    assert np.allclose(tm.A.diagonal(), basis.mass)
    fm = FunctionalMapping(tm, tm)
    for m in (fm.mesh1, fm.mesh2):
        m.eigenvalues, m.eigenvectors = basis.evals, basis.evecs
    fm.descr1 = fm.descr2 = F
    fm._k1 = fm._k2 = CFG.k
    O1, O2 = fm._compute_orientation_op(reversing=True)
    D1, _ = fm._compute_descr_op()
    ops = template["ops"]
    scale = np.abs(ops.orient).max()
    assert scale > 0
    np.testing.assert_allclose(ops.orient, O1, atol=1e-10 * scale)
    np.testing.assert_allclose(-ops.orient, O2, atol=1e-10 * scale)
    np.testing.assert_allclose(ops.dcomm, D1, atol=1e-10 * np.abs(D1).max())
    np.testing.assert_allclose(ops.descr, fm.mesh1.project(F, k=CFG.k), atol=1e-10)
    # Flipping every face flips the orientation operators (and nothing else).
    flipped = bl.orientation_operators(mesh.faces[:, ::-1], basis.evecs[:, : CFG.k], F)
    # equal up to float64 round-off of sums over every face (entries that are 0 in exact
    # arithmetic come out ~1e-12 of the largest, in either summation order)
    np.testing.assert_allclose(flipped, -ops.orient, atol=1e-10 * scale)


def test_energy_matches_pyfm(template):
    """Same weights (pyFM's canonical normalisation) and same energy as pyFM at a random C."""
    import pyFM.optimize as popt
    from pyFM.optimize.weights import canonical_taus, resolvent_mask

    ops = template["ops"]
    ev = ops.evals
    C = np.random.default_rng(0).normal(size=(CFG.k, CFG.k))
    for orientation in ("preserving", "reversing"):
        args, _ = _args64(ops, ops, orientation)
        mask = resolvent_mask(ev, ev, CFG.gamma)
        np.testing.assert_allclose(args[6], mask, rtol=1e-12)
        ops_o = (ops.orient, args[5])
        taus = canonical_taus(ops.descr, ops.descr, (ops.dcomm, ops.dcomm), ops_o, mask)
        w = np.array([CFG.w_descr, CFG.w_lap, CFG.w_dcomm, CFG.w_orient])
        w = w / w.sum() / np.array(taus)
        np.testing.assert_allclose(args[7], w, rtol=1e-10)
        e_pyfm = popt.energy_func_std(C, *w, ops.descr, ops.descr, (ops.dcomm, ops.dcomm), ops_o, mask)
        e_ours = float(bl.fmap_energy(jnp.asarray(C, jnp.float32), *(jnp.asarray(a, jnp.float32) for a in args)))
        e_np, _ = _energy_np(C, *args)
        assert e_ours == pytest.approx(e_pyfm, rel=1e-4)
        assert e_np == pytest.approx(e_pyfm, rel=1e-10)


def test_orientation_term_prefers_the_right_map(template):
    """On an exactly mirror-symmetric shape: the preserving energy is ~0 at the identity and
    large at the mirror map; the reversing one the other way round; without the orientation
    term both maps are (nearly) equally good (WKS cannot tell them apart)."""
    ops, C_id, C_sym = template["ops"], template["C_id"], template["C_sym"]
    assert np.linalg.norm(C_id - C_sym) > 1.0  # the two maps really differ
    E = {}
    for orientation in ("preserving", "reversing", None):
        args, _ = _args64(ops, ops, orientation)
        E[orientation] = (_energy_np(C_id, *args)[0], _energy_np(C_sym, *args)[0])
    (p_id, p_sym), (r_id, r_sym), (n_id, n_sym) = E["preserving"], E["reversing"], E[None]
    assert p_id < 1e-3 * p_sym
    assert r_sym < 1e-3 * r_id
    # Orientation term alone: (C O - O C) vanishes at the identity, (C O + O C) at the mirror.
    args_p, _ = _args64(ops, ops, "preserving")
    only_orient = np.array([0, 0, 0, 1.0])
    assert _energy_np(C_id, *args_p[:-1], only_orient)[0] < 1e-6 * _energy_np(C_sym, *args_p[:-1], only_orient)[0]
    assert max(n_id, n_sym) < 1e-3 * min(p_sym, r_id)


def test_lbfgs_decreases_energy_and_finds_the_map(template):
    ops, C_id, C_sym = template["ops"], template["C_id"], template["C_sym"]
    for orientation, target, other in (("preserving", C_id, C_sym), ("reversing", C_sym, C_id)):
        C, info = bl.fmap_from_operators(ops, ops, orientation, CFG, return_info=True)
        assert info["method"] == "lbfgs"
        assert info["energy"] < 1e-3 * info["energy_init"]
        assert np.linalg.norm(C - target) < 0.1 * np.linalg.norm(C - other)
        assert C[0, 0] == pytest.approx(1.0) and np.allclose(C[1:, 0], 0.0)  # the fixed constant column


def test_lbfgs_matches_float64_scipy(template):
    """The jit-compiled float32 L-BFGS lands on the float64 scipy minimiser of the same energy.

    Source and target differ (the target's descriptors are those of the mirror image, its
    basis the same) so that the problem is not trivially solved by the identity."""
    ops = template["ops"]
    rng = np.random.default_rng(1)
    # A perturbed target: random orthogonal mixing of eigenvectors 1..k-1 within small blocks.
    Q = np.eye(CFG.k)
    for s in range(1, CFG.k - 1, 2):
        t = rng.uniform(-0.5, 0.5)
        Q[s:s + 2, s:s + 2] = [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]
    tgt = ops._replace(descr=Q @ ops.descr, dcomm=Q @ ops.dcomm @ Q.T, orient=Q @ ops.orient @ Q.T)
    for orientation in ("reversing",):
        args, c0 = _args64(ops, tgt, orientation)

        def fun(x):
            C = np.concatenate([c0[:, None], x.reshape(CFG.k, CFG.k - 1)], axis=1)
            e, g = _energy_np(C, *args)
            return e, g[:, 1:].ravel()

        res = scipy.optimize.minimize(fun, np.zeros(CFG.k * (CFG.k - 1)), jac=True, method="L-BFGS-B",
                                      options=dict(maxiter=20000, ftol=1e-15, gtol=1e-12))
        C_ref = np.concatenate([c0[:, None], res.x.reshape(CFG.k, CFG.k - 1)], axis=1)
        C, info = bl.fmap_from_operators(ops, tgt, orientation, CFG, return_info=True)
        e_ref = _energy_np(C_ref, *args)[0]
        e_ours = _energy_np(C.astype(np.float64), *args)[0]
        e_init = _energy_np(np.concatenate([c0[:, None], np.zeros((CFG.k, CFG.k - 1))], 1), *args)[0]
        assert e_ours <= e_ref + 1e-4 * (e_init - e_ref)
        assert np.linalg.norm(C - C_ref) < 1e-2 * np.linalg.norm(C_ref)


def test_closed_form_is_the_minimiser(template):
    """Descriptor + Laplacian only: the closed form has zero gradient and beats L-BFGS's energy."""
    ops = template["ops"]
    cfg = CFG.descriptor_laplacian_only()
    rng = np.random.default_rng(2)
    tgt = ops._replace(descr=ops.descr + 0.05 * rng.normal(size=ops.descr.shape))
    C, info = bl.fmap_from_operators(ops, tgt, None, cfg, return_info=True)
    assert info["method"] == "closed_form"
    args, c0 = _args64(ops, tgt, None, cfg)
    e, g = _energy_np(C.astype(np.float64), *args)
    _, g0 = _energy_np(np.concatenate([c0[:, None], np.zeros((cfg.k, cfg.k - 1))], 1), *args)
    assert np.linalg.norm(g[:, 1:]) < 1e-4 * np.linalg.norm(g0[:, 1:])
    C_lb = bl.fmap_from_operators(ops, tgt, None, dataclasses.replace(cfg, closed_form=False))
    assert e <= _energy_np(C_lb.astype(np.float64), *args)[0] + 1e-9


def test_axiomatic_maps_on_the_template(template):
    """Self-symmetry (reversing) recovers the mirror map; the direct self-map the identity."""
    mesh, sym, basis = template["mesh"], template["sym"], template["basis"]
    a = bl.prepare_shape(mesh, basis, CFG, use_cache=False)
    assert a.evecs.shape[0] % CFG.quantum == 0 and a.mask.sum() == mesh.n_vertices
    out = bl.axiomatic_maps(a, a, CFG, kinds=("direct", "self_symmetry"))
    n = mesh.n_vertices
    for kind, truth in (("direct", np.arange(n)), ("self_symmetry", sym)):
        for stage in ("raw", "zoomout"):
            p2p = out[kind][stage]
            assert p2p.shape == (n,) and p2p.min() >= 0 and p2p.max() < n
            assert np.mean(p2p == truth) > 0.5, (kind, stage, np.mean(p2p == truth))
    with pytest.raises(ValueError):
        bl.axiomatic_maps(a, a, CFG, kinds=("symmetric",), orientation_term=False)


def test_pyfm_maps_runs(template, tmp_path):
    """pyFM's pipeline through the benchmarks' peer wrapper: right lengths, and its self-symmetry
    finds the mirror."""
    import os
    import sys

    from dfmjax.mesh import save_off

    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))
    from pyfm_peer import pyfm_maps

    mesh, sym = template["mesh"], template["sym"]
    path = str(tmp_path / "t.off")
    save_off(path, mesh)
    out = pyfm_maps(path, None, kinds=("self_symmetry",), cfg=CFG, k_process=64)
    p2p = out["self_symmetry"]["zoomout"]
    assert p2p.shape == (mesh.n_vertices,)
    assert np.mean(p2p == sym) > 0.5
