"""Perturbed copies of a dataset (dfmjax.perturb_dataset) and the robustness script's masked scoring."""

import os
import subprocess
import sys

import numpy as np
import pytest

from dfmjax import perturb as P
from dfmjax import perturb_dataset as PD
from dfmjax import synthetic
from dfmjax.datasets import ShapeDataset
from dfmjax.errors import DfmError
from dfmjax.geodesic import GeodesicDistances

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
KINDS = ("noise", "holes")
LEVELS = (1, 3)
SEED = 3


@pytest.fixture(scope="module")
def family(tmp_path_factory):
    return synthetic.write_family(str(tmp_path_factory.mktemp("family") / "fam"), n_train=2, n_test=0, n_subdiv=1)


@pytest.fixture(scope="module")
def perturbed(family, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("perturbed") / "p")
    PD.write_perturbed_dataset(family, out, kinds=KINDS, levels=LEVELS, seed=SEED, train_names=["synth_000"],
                               train_levels=[1], progress=False)
    return out


def _redo(src, name):
    """The perturbation behind a written shape, recomputed from the source dataset."""
    base, kind, level = PD.parse_name(name)
    lms = {"vts": src.landmarks(base), "sym": src.sym_landmarks(base)}
    return P.perturb(src.mesh(base), lms, kind, level, PD.perturbation_seed(SEED, base, kind))


def test_names_round_trip():
    for kind in P.KINDS:
        assert PD.parse_name(PD.perturbed_name("tr_reg_080", kind, 4)) == ("tr_reg_080", kind, 4)
    assert PD.parse_name("horse10") == ("horse10", None, None)


def test_written_dataset_reads_and_splits(family, perturbed):
    ds = ShapeDataset(perturbed)
    man = PD.read_manifest(perturbed)
    assert man["complete"] and not man["rejected"], man["rejected"]
    bases = ["synth_000", "synth_001"]
    expected = set(bases) | {PD.perturbed_name(b, k, lv) for b in bases for k in KINDS for lv in LEVELS}
    assert set(ds.names) == expected
    assert os.path.basename(ds.mesh_dir) == "shapes"  # the source's layout
    n_lm = len(ShapeDataset(family).landmarks("synth_000"))
    for n in ds.names:
        ds.mesh(n)  # validated on load
        assert len(ds.landmarks(n)) == n_lm and len(ds.sym_landmarks(n)) == n_lm
    assert set(ds.split("train")) == {"synth_000", "synth_000__noise_1", "synth_000__holes_1"}
    assert set(ds.split("test")) == expected - set(ds.split("train"))


def test_masks_match_kept_rows(family, perturbed):
    src, ds = ShapeDataset(family), ShapeDataset(perturbed)
    dropped = 0
    for n in ds.names:
        mv, ms = PD.landmark_masks(ds, n)
        if PD.parse_name(n)[1] is None:
            assert mv.all() and ms.all()
            np.testing.assert_array_equal(ds.landmarks(n), src.landmarks(n))
            continue
        r = _redo(src, n)
        np.testing.assert_array_equal(mv, r.kept["vts"])
        np.testing.assert_array_equal(ms, r.kept["sym"])
        np.testing.assert_array_equal(ds.landmarks(n)[mv], r.landmarks["vts"])
        np.testing.assert_array_equal(ds.sym_landmarks(n)[ms], r.landmarks["sym"])
        assert np.all(ds.landmarks(n)[~mv] == PD.PLACEHOLDER - 1)
        np.testing.assert_array_equal(ds.mesh(n).faces, r.mesh.faces)
        np.testing.assert_allclose(ds.mesh(n).vertices, r.mesh.vertices, rtol=1e-7, atol=1e-9)
        # masked ground truth: only rows real on both sides, and every row indexes a real vertex
        gt = PD.masked_ground_truth(ds, PD.parse_name(n)[0], n, "symmetric")
        assert len(gt.src) == int(ms.sum()) and gt.tgt.max() < ds.mesh(n).n_vertices
        dropped += int((~mv).sum())
        if PD.parse_name(n)[1] == "noise":
            assert mv.all() and ms.all()
    assert dropped > 0  # the holes did drop landmarks, so the mask checks above are not vacuous


def test_deterministic_reused_and_safe(family, perturbed, tmp_path):
    again = PD.write_perturbed_dataset(family, str(tmp_path / "again"), kinds=KINDS, levels=LEVELS, seed=SEED,
                                       train_names=["synth_000"], train_levels=[1], use_cache=False, progress=False)
    man = PD.read_manifest(perturbed)
    files = [p for s in man["shapes"] for p in s["files"]] + ["train.txt", "test.txt"]
    for p in files:
        with open(os.path.join(perturbed, p), "rb") as a, open(os.path.join(again, p), "rb") as b:
            assert a.read() == b.read(), p
    # a second call with the same parameters reuses the folder as is
    path = os.path.join(perturbed, files[0])
    before = os.stat(path).st_mtime_ns
    PD.write_perturbed_dataset(family, perturbed, kinds=KINDS, levels=LEVELS, seed=SEED, train_names=["synth_000"],
                               train_levels=[1], progress=False)
    assert os.stat(path).st_mtime_ns == before
    # a different seed gives a different noise field
    other = PD.write_perturbed_dataset(family, str(tmp_path / "other"), names=["synth_000"], kinds=["noise"],
                                       levels=[1], seed=SEED + 1, progress=False)
    assert not np.allclose(ShapeDataset(other).mesh("synth_000__noise_1").vertices,
                           ShapeDataset(perturbed).mesh("synth_000__noise_1").vertices)
    # never writes into a folder of someone else's files
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("x")
    with pytest.raises(DfmError, match="refusing"):
        PD.write_perturbed_dataset(family, str(foreign), kinds=["noise"], levels=[1], progress=False)


def test_masked_scoring_floor(family, perturbed):
    """The identity scores the metric's floor on noise-only copies (0 here: the generated family's
    landmarks are exact), a wrong map does not; on a holed copy the vertex-to-its-copy map scores the
    floor on the masked rows, while the unmasked placeholder rows would not."""
    from dfmjax.metrics import landmark_errors

    src, ds = ShapeDataset(family), ShapeDataset(perturbed)
    a = "synth_000"
    n_a = ds.mesh(a).n_vertices
    ident = np.arange(n_a)
    floor = PD.masked_landmark_errors(ident, ds, a, a, "direct", GeodesicDistances(ds.mesh(a), mode="dijkstra"))
    assert floor.mean() == 0.0
    for lv in LEVELS:
        b = PD.perturbed_name(a, "noise", lv)
        geo_b = GeodesicDistances(ds.mesh(b), mode="dijkstra")
        e = PD.masked_landmark_errors(ident, ds, a, b, "direct", geo_b)
        assert len(e) == len(ds.landmarks(a)) and e.mean() == floor.mean()
        assert PD.masked_landmark_errors(np.roll(ident, 7), ds, a, b, "direct", geo_b).mean() > 0.01
    b = PD.perturbed_name(a, "holes", 3)
    r = _redo(src, b)
    p2p = np.full(n_a, r.mesh.n_vertices - 1, np.int64)  # removed vertices: anywhere (never scored)
    p2p[r.p2p_to_input] = np.arange(r.mesh.n_vertices)
    geo_b = GeodesicDistances(ds.mesh(b), mode="dijkstra")
    gt = PD.masked_ground_truth(ds, a, b, "direct")
    assert 0 < len(gt.src) < len(ds.landmarks(a))
    assert PD.masked_landmark_errors(p2p, ds, a, b, "direct", geo_b).max() == 0.0
    rows = np.zeros(len(ds.landmarks(a)), bool)
    rows[::3] = True  # a fixed subset of template rows (the script's --max_landmarks)
    sub = PD.masked_ground_truth(ds, a, b, "direct", rows)
    assert 0 < len(sub.src) < len(gt.src) and set(sub.src) <= set(gt.src)
    # unmasked rows (placeholders taken as real landmarks) would score wrongly
    from dfmjax.datasets import GroundTruth

    unmasked = GroundTruth(ds.landmarks(a), ds.landmarks(b), "direct")
    assert landmark_errors(p2p, unmasked, geo_b).mean() > 0.0
    # ShapeDataset.ground_truth itself honours the masks
    assert len(ds.ground_truth(a, b, "direct").src) == len(gt.src)


def test_script_rejects_bad_split_in_one_line():
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    p = subprocess.run([sys.executable, os.path.join(REPO, "experiments", "robustness.py"), "--train_horses",
                        "horse99", "--out_json", "", "--out_md", "", "--out_png", ""],
                       capture_output=True, text=True, env=env, timeout=120)
    assert p.returncode != 0
    assert "Traceback" not in p.stderr
    assert "horse99" in p.stderr.strip().splitlines()[-1]


def test_aggregates_and_tabulates_per_group():
    """The robustness table's numbers are means of the per-pair records, per group, kind, level and target
    (dfmjax.robustness, which the script only calls)."""
    from dfmjax.robustness import robustness_aggregate

    def rec(target, base, kind, level, d, s, group):
        return dict(source="h0", target=target, group=group, base=base, kind=kind, level=level,
                    raw={"direct": d, "symmetric": s}, zoomout={"direct": d / 2, "symmetric": s / 2})

    recs = [rec("h1", "h1", "clean", None, 2.0, 3.0, "clean"), rec("h2", "h2", "clean", None, 4.0, 5.0, "clean"),
            rec("h1__noise_1", "h1", "noise", 1, 6.0, 7.0, "perturbed"),
            rec("h2__noise_2", "h2", "noise", 2, 10.0, 11.0, "perturbed")]
    res = robustness_aggregate(recs, ["raw", "zoomout"], ["noise"], [1, 2])
    assert res["clean"]["raw"] == {"direct": 3.0, "symmetric": 4.0} and res["clean"]["n_pairs"] == 2
    assert res["perturbed"]["zoomout"]["direct"] == 4.0
    assert res["per_kind_level"]["noise"]["2"]["raw"]["symmetric"] == 11.0
    assert res["per_target_horse"]["h2"]["perturbed"]["raw"]["direct"] == 10.0
    assert res["per_target_horse"]["h1"]["clean"]["zoomout"]["symmetric"] == 1.5
