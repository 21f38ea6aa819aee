"""The generalisation table's pair selection and cells, and code keys over import closures."""

import os

import pytest

from dfmjax.codekey import code_key
from dfmjax.generalisation import RIGID_SETS, canonical, cell, cycle_pairs, markdown, within


def test_cycle_pairs_pair_each_source_with_a_copy_of_the_next():
    src = ["a", "b", "c"]
    cand = [("a", "c__so3"), ("a", "b__so3"), ("b", "a__so3"), ("b", "c__so3"), ("c", "a__so3"), ("c", "b__so3")]
    assert cycle_pairs(src, cand) == [("a", "b__so3"), ("b", "c__so3"), ("c", "a__so3")]
    # plain names (faust_test): a -> b, b -> c, c -> a; a missing candidate is skipped
    plain = [("a", "b"), ("b", "c"), ("c", "a"), ("a", "c")]
    assert cycle_pairs(src, plain) == [("a", "b"), ("b", "c"), ("c", "a")]
    assert cycle_pairs(src, [("a", "b")]) == [("a", "b")]
    assert canonical("tr_reg_081__resampled_3") == "tr_reg_081" and canonical("tr_reg_081") == "tr_reg_081"
    assert set(RIGID_SETS) == {"faust_so3", "faust_rigid_scale", "faust_flipped"}  # resampled is not rigid


def test_cells_and_the_ten_percent_rule():
    res = {"n_pairs": 2, "raw": {"direct": 3.0, "symmetric": 4.0, "self_symmetry": 5.0},
           "zoomout": {"direct": 2.0, "symmetric": 3.0, "self_symmetry": 2.5}}
    c = cell(res)
    assert c["direct_raw"] == 3.0 and c["self_symmetry_zoomout"] == 2.5 and c["n_pairs"] == 2
    assert within(2.2, 2.0) and not within(2.21, 2.0) and within(None, 2.0) is None
    worse = dict(c, direct_zoomout=2.5)
    doc = {"shipped_model": "m", "rows": {"m": {"sets": {"faust_test": c, "faust_so3": c}},
                                          "n": {"sets": {"faust_test": c, "faust_so3": worse}}}}
    md = markdown(doc)
    assert "| m (shipped) |" in md
    m_line = [ln for ln in md.splitlines() if ln.startswith("| m ")][0]
    n_line = [ln for ln in md.splitlines() if ln.startswith("| n ")][0]
    assert m_line.rstrip(" |").endswith("✓") and n_line.rstrip(" |").endswith("✗")


@pytest.fixture
def toy_package(tmp_path):
    pkg = tmp_path / "toy"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "low.py").write_text("X = 1\n")
    (pkg / "mid.py").write_text("def f():\n    from toy.low import X\n    return X\n")  # a lazy import counts
    (pkg / "top.py").write_text("from toy import mid\n")
    (pkg / "other.py").write_text("Y = 2\n")
    return pkg


def test_code_key_follows_the_import_closure(toy_package):
    key = lambda: code_key(str(toy_package), modules=["top"])  # noqa: E731
    full = code_key(str(toy_package))
    k0 = key()
    (toy_package / "other.py").write_text("Y = 3\n")  # not imported by top: same key
    assert key() == k0 and code_key(str(toy_package)) != full
    (toy_package / "low.py").write_text("X = 2\n")  # imported (lazily, through mid): new key
    assert key() != k0
    os.remove(toy_package / "other.py")
    assert len(key()) == 16


def test_a_record_is_reused_only_with_the_same_key(tmp_path):
    import json

    from dfmjax.records import reusable_record

    path = str(tmp_path / "rec.json")
    key = {"code_key": "abc", "pairs": [["a", "b"]], "align": {"rounds_deg": [20.0]}}
    assert reusable_record(path, key) is None  # nothing written yet
    with open(path, "w") as f:
        json.dump(dict(key, cell={"direct_raw": 3.0}), f)
    assert reusable_record(path, key)["cell"] == {"direct_raw": 3.0}
    assert reusable_record(path, dict(key, code_key="abd")) is None  # other code
    assert reusable_record(path, dict(key, align={"rounds_deg": []})) is None  # other settings
    assert reusable_record(path, dict(key, adapt=None)) is not None  # a key absent from both is equal
    assert reusable_record(path, dict(key, adapt={"steps": 200})) is None
