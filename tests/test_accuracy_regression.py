"""The shipped default reproduces its committed FAUST_r record (an accuracy regression test).

``benchmarks/results/default_test380.json`` is what ``experiments/evaluate.py --checkpoint faust
--pairs test`` wrote for the 380 test pairs with no refinement flags: exactly the maps that a plain
``Matcher.pretrained().match(a, b)`` returns. Two of its pairs are matched again here and scored
with exact geodesics; each mean error must come within 2% of the committed per-pair value. A
change to the model, the refinement, the candidate choice or the metric that moves the numbers
fails this test.
"""

import json
import os

import numpy as np
import pytest

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RECORD = os.path.join(REPO, "benchmarks", "results", "default_test380.json")
PAIRS = (("tr_reg_080", "tr_reg_081"), ("tr_reg_080", "tr_reg_085"))
TOLERANCE = 0.02  # relative


def committed(a: str, b: str) -> dict:
    assert os.path.isfile(RECORD), f"{RECORD} is missing: the shipped default's 380-pair record"
    with open(RECORD) as f:
        res = json.load(f)
    assert res["candidates"] is not None and res["n_pairs"] == 380, "the record is not the default path's"
    rows = [p for p in res["zoomout"]["per_pair"] if (p["source"], p["target"]) == (a, b)]
    assert len(rows) == 1, f"{a} -> {b} is not in {RECORD}"
    return rows[0]


@pytest.mark.realdata
def test_shipped_default_reproduces_its_committed_records(faust_root):
    from dfmjax.datasets import ShapeDataset
    from dfmjax.geodesic import GeodesicDistances
    from dfmjax.inference import Matcher
    from dfmjax.metrics import landmark_errors

    ds = ShapeDataset(faust_root)
    matcher = Matcher.pretrained()  # no argument: the default model and its default path
    prepared = {n: matcher.prepare(ds.mesh(n)) for n in {n for p in PAIRS for n in p}}
    for a, b in PAIRS:
        want = committed(a, b)
        r = matcher.match_prepared(prepared[a], prepared[b])
        geo = GeodesicDistances(ds.mesh(b), mode="exact", cutoff=0.08)
        for kind, name in (("direct", "direct_ab"), ("symmetric", "symmetric_ab")):
            got = 100 * float(landmark_errors(r.refined[name], ds.ground_truth(a, b, kind), geo).mean())
            print(f"{a} -> {b} {kind}: {got:.4f} (committed {want[kind]:.4f}, chosen {r.chosen[name]})")
            assert np.isfinite(got) and abs(got - want[kind]) <= TOLERANCE * want[kind], (a, b, kind, got, want[kind])
