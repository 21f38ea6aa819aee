"""Large meshes through proxies (dfmjax.proxy), the stage lines (dfmjax.progress) and the pair cache
(dfmjax.match_run), on small generated shapes subdivided into "large" ones."""

import os
import subprocess
import sys

import numpy as np
import pytest

from dfmjax import cache, proxy, proxy_cost, synthetic
from dfmjax.errors import DfmError
from dfmjax.mesh import Mesh, save_off, unique_edges, validate_mesh
from dfmjax.subdivide import subdivide

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def shapes():
    """Two generated humans (688 vertices) with the landmarks and their mirror partners, and
    each subdivided 3 times per edge (~6k vertices, the same surface; coarse vertices first)."""
    tpl = synthetic.generate_template(1)
    out = []
    for s in (1, 2):
        m, lm, sym = synthetic.generate_shape(tpl, s, name=f"fig{s}")
        v, f = subdivide(m.vertices, m.faces, 3)
        out.append((m, lm, sym, Mesh(v, f, f"fig{s}_fine")))
    return out


def _spacing(mesh):
    e, _ = unique_edges(mesh.faces)
    return float(np.linalg.norm(mesh.vertices[e[:, 0]] - mesh.vertices[e[:, 1]], axis=1).mean())


def test_proxy_is_a_clean_closed_mesh_on_the_surface(shapes):
    from dfmjax.surface import closest_on_surface

    coarse, _, _, full = shapes[0]
    p = proxy.build_proxy(full, 400)
    validate_mesh(p.mesh)  # manifold, no isolated vertex, no degenerate face
    _, counts = unique_edges(p.mesh.faces)
    assert (counts == 2).all()  # closed, as the input
    assert 380 <= p.mesh.n_vertices <= 400
    assert p.region.shape == (full.n_vertices,) and p.region.min() >= 0 and p.region.max() < p.mesh.n_vertices
    assert p.vertex_ids.max() < full.n_vertices
    d, _, _ = closest_on_surface(full.vertices, full.faces, p.mesh.vertices)
    assert d.max() < 1e-6 * np.ptp(full.vertices, axis=0).max()  # the vertices lie on the full surface
    # a full vertex's region is a nearby proxy vertex
    far = np.linalg.norm(full.vertices - p.mesh.vertices[p.region], axis=1)
    assert np.percentile(far, 99) < 1.5 * _spacing(p.mesh)
    # same winding as the input: the signed volume keeps its sign
    from dfmjax.mesh import signed_volume

    assert np.sign(signed_volume(p.mesh.vertices, p.mesh.faces)) == np.sign(signed_volume(full.vertices, full.faces))
    # cached by content: the second call reads it back
    with cache.recording() as events:
        q = proxy.build_proxy(full, 400)
    assert events == [("proxy", True)] and np.array_equal(q.mesh.faces, p.mesh.faces)


def test_lifted_identity_is_the_identity_and_exact_at_proxy_vertices(shapes):
    _, _, _, full = shapes[0]
    p = proxy.build_proxy(full, 400)
    ident = np.arange(p.mesh.n_vertices)
    near = proxy.lift_map(ident, full, p, full, p, mode="nearest")
    lin = proxy.lift_map(ident, full, p, full, p)
    assert lin.shape == (full.n_vertices,) and lin.dtype == np.int64
    assert np.array_equal(lin[p.vertex_ids], p.vertex_ids)  # the proxy map itself at proxy vertices
    d = lambda y: np.linalg.norm(full.vertices[y] - full.vertices, axis=1).mean()  # noqa: E731
    h = _spacing(p.mesh)
    assert d(near) < 0.6 * h  # each vertex goes to its region's proxy vertex
    assert d(lin) < 0.2 * d(near)  # the linear lift puts it (nearly) back where it was


def test_lifted_symmetry_agrees_with_the_coarse_map(shapes):
    """The mirror map of the coarse shape (landmark -> its partner), built on the proxies of the
    subdivided shape and lifted to its ~6k vertices, sends every coarse landmark to its partner
    within a fraction of the proxy's spacing."""
    from scipy.spatial import cKDTree

    coarse, lm, sym, full = shapes[0]
    p = proxy.build_proxy(full, 600)
    pv = p.mesh.vertices
    # the proxy-level map: each proxy vertex goes to the proxy vertex nearest the partner of its
    # nearest landmark
    _, near_lm = cKDTree(full.vertices[lm]).query(pv)
    T = cKDTree(pv).query(full.vertices[sym[near_lm]])[1]
    lifted = proxy.lift_map(T, full, p, full, p)
    err = np.linalg.norm(full.vertices[lifted[lm]] - full.vertices[sym], axis=1)
    h = _spacing(p.mesh)
    assert np.median(err) < 1.0 * h
    nearest = proxy.lift_map(T, full, p, full, p, mode="nearest")
    err_n = np.linalg.norm(full.vertices[nearest[lm]] - full.vertices[sym], axis=1)
    assert err.mean() <= err_n.mean() * 1.05  # the linear lift is no worse than the nearest-vertex one


def test_estimate_line_and_refusal():
    cfg = proxy.ProxyConfig()
    big = proxy_cost.estimate(1_000_000, 1_000_000, cfg)
    assert big.proxy is cfg and big.seconds > 0 and big.bytes > proxy_cost.FIXED_BYTES
    line = proxy_cost.estimate_line(big, 1_000_000, 1_000_000, available=20e9)
    assert line.startswith("estimate: matching 1,000,000 and 1,000,000 vertices through proxies")
    assert "GB of memory (20.0 GB available)" in line and "\n" not in line
    direct = proxy_cost.estimate(1_000_000, 1_000_000, None)
    assert direct.bytes > 2 * big.bytes and direct.seconds > 100 * big.seconds
    with pytest.raises(DfmError, match=r"not enough memory.*--proxy on"):
        proxy_cost.check_fits(direct, 1_000_000, 1_000_000, available=8e9)
    proxy_cost.check_fits(big, 1_000_000, 1_000_000, available=8e9)  # fits: no error
    with pytest.raises(DfmError, match="decimate"):
        proxy_cost.check_fits(big, 1_000_000, 1_000_000, available=1e9)
    # which pairs go through proxies
    tiny = Mesh(np.eye(3), np.array([[0, 1, 2]]), "t")
    many = Mesh(np.zeros((30000, 3)), np.array([[0, 1, 2]]), "m")
    assert proxy.resolve(None, tiny, tiny) is None and proxy.resolve(None, tiny, many) is not None
    assert proxy.resolve(False, many, many) is None and proxy.resolve(True, tiny, tiny) is not None
    cloud = Mesh(np.zeros((30000, 3)), np.zeros((0, 3), np.int64), "c")
    assert proxy.resolve(None, cloud, many) is None  # a point cloud has no proxy


def test_progress_lines_say_what_came_from_the_cache(tmp_path):
    import io

    from dfmjax.progress import Progress, format_seconds

    out = io.StringIO()
    pr = Progress(stream=out)
    compute = lambda: {"x": np.arange(3)}  # noqa: E731
    with pr.stage("thing"):
        cache.cached_arrays("kind_a", "k1", compute)
    with pr.stage("thing again"):
        cache.cached_arrays("kind_a", "k1", compute)
    lines = out.getvalue().splitlines()
    assert lines[0] == "thing ..." and lines[1].startswith("thing: ") and "(computed: kind_a)" in lines[1]
    assert lines[3].endswith("(cached: kind_a)")
    silent = io.StringIO()
    with Progress(False, stream=silent).stage("x"):
        pass
    assert silent.getvalue() == ""
    assert format_seconds(3.21) == "3.2 s" and format_seconds(125) == "2 min 05 s"


def test_pair_cache_round_trip(tmp_path):
    from dfmjax.fmaps import SixMaps
    from dfmjax.inference import MatchResult
    from dfmjax.match_run import load_result, save_result

    rng = np.random.default_rng(0)
    maps = {n: rng.integers(0, 50, 40) for n in ("direct_ab", "self_a")}
    r = MatchResult(SixMaps(*[rng.standard_normal((3, 3)).astype(np.float32) for _ in range(6)]), maps, maps, {},
                    {"direct_ab": 0.5, "self_a": 0.9}, {"direct_ab": "network", "self_a": "axiomatic"},
                    {"network": maps, "axiomatic": maps}, {"network": {"direct_ab": {"e": 1.0}}})
    path = str(tmp_path / "r.npz")
    save_result(path, r)
    back = load_result(path)
    assert back.confidence == r.confidence and back.chosen == r.chosen and back.energies == r.energies
    for part in ("raw", "refined"):
        for n in maps:
            assert np.array_equal(getattr(back, part)[n], maps[n]) and getattr(back, part)[n].dtype == np.int64
    assert np.array_equal(back.candidates["axiomatic"]["self_a"], maps["self_a"])
    assert np.array_equal(back.fmaps.self_m, r.fmaps.self_m)
    with open(path, "wb") as f:
        f.write(b"not an npz")
    assert load_result(path) is None


def test_match_through_proxies_lifts_every_map(shapes):
    """Matcher.match above the threshold: every map has an entry per full vertex, and at the
    proxies' own vertices it is the proxies' map (one network compilation, no refinement)."""
    from dfmjax.inference import POINT_MAPS, Matcher

    (_, _, _, fa), (_, _, _, fb) = shapes
    m = Matcher.pretrained("faust_wks", k_refine=0)
    cfg = proxy.ProxyConfig(above=1000, n_vertices=700)
    r = m.match(fa, fb, refine=False, proxy=cfg)
    pa, pb = proxy.build_proxy(fa, 700), proxy.build_proxy(fb, 700)
    rp = m.match(pa.mesh, pb.mesh, refine=False, proxy=False)
    n = {"a": fa.n_vertices, "b": fb.n_vertices}
    for k in POINT_MAPS:
        src, tgt = ("b", "a") if k in ("direct_ba", "symmetric_ba") else ("a", "a") if k == "self_a" else \
            ("b", "b") if k == "self_b" else ("a", "b")
        assert r.raw[k].shape == (n[src],) and 0 <= r.raw[k].min() and r.raw[k].max() < n[tgt]
        ps, pt = {"a": pa, "b": pb}[src], {"a": pa, "b": pb}[tgt]
        assert np.array_equal(r.raw[k][ps.vertex_ids], pt.vertex_ids[rp.raw[k]])
    for f in r.fmaps._fields:
        assert np.allclose(getattr(r.fmaps, f), getattr(rp.fmaps, f), atol=1e-5)
    # below the threshold (or proxy=False) the meshes are matched as they are
    assert proxy.resolve(cfg, pa.mesh, pb.mesh) is None


def test_match_command_stage_lines_and_warm_rerun(tmp_path, shapes):
    """dfmjax-match on a "large" pair: the estimate line, a stage line per stage (the proxies,
    eigenbasis and operators, network, maps, lift, writing), and a rerun that reads the pair
    from the cache; --quiet prints none of them."""
    (_, _, _, fa), (_, _, _, fb) = shapes
    pa, pb = str(tmp_path / "a.off"), str(tmp_path / "b.off")
    save_off(pa, fa)
    save_off(pb, fb)
    env = dict(os.environ, DFMJAX_CACHE=cache.cache_dir())
    cmd = [sys.executable, "-c", "from dfmjax.cli_match import run; run()", "--source", pa, "--target", pb,
           "--refinement", "none",
           "--candidates", "none", "--proxy_above", "1000", "--proxy_vertices", "1000", "--ply=false"]

    def run(out, *extra):
        p = subprocess.run(cmd + ["--out_dir", str(tmp_path / out), *extra], capture_output=True, text=True, env=env,
                           cwd=REPO, timeout=900)
        assert p.returncode == 0, p.stderr[-2000:]
        return p.stderr

    cold = run("cold")
    assert "\nestimate: matching 6," in cold and "through proxies of about 1,000 vertices" in cold
    for stage in ("loading ", "proxy of a (", "eigenbasis and operators of a (", "network (descriptors",
                  "functional maps", "lifting the maps to", "writing "):
        assert f"\n{stage}" in "\n" + cold, (stage, cold)
    assert "(computed: proxy)" in cold
    warm = run("warm")
    assert "maps of this pair from the cache" in warm and "cached: pair" in warm
    assert "eigenbasis" not in warm  # nothing per shape is redone
    for name in ("a__b.direct.txt", "b.self_symmetry.txt"):
        assert open(tmp_path / "cold" / "raw" / name).read() == open(tmp_path / "warm" / "raw" / name).read()
    quiet = run("quiet", "--quiet")
    assert "estimate:" not in quiet and " ..." not in quiet
    # a run that cannot fit is refused before any work: one line naming the flag that makes it fit
    # (matched as they are the pair needs ~1.1 GB by the estimate, through proxies ~1.0 GB)
    p = subprocess.run(cmd + ["--out_dir", str(tmp_path / "refused"), "--proxy", "off"], capture_output=True,
                       text=True, env=dict(env, DFMJAX_MEMORY_LIMIT="1.15e9"), cwd=REPO, timeout=600)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and "PjRt-IFRT" not in ln]
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert lines[0].startswith("error: not enough memory") and "--proxy on" in lines[0]
    assert not os.path.exists(tmp_path / "refused" / "README.txt")
