"""Committed tables equal their committed per-pair records; the reproduce table's aggregation and
"target met" logic; the code hash that keys result caches."""

import json
import os
import re
import shutil
import sys

import numpy as np
import pytest

from dfmjax import reporting as rep
from dfmjax import rerender

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RESULTS = os.path.join(REPO, "benchmarks", "results")
sys.path.insert(0, os.path.join(REPO, "benchmarks"))

from reproduce_rows import EXTRA_LEARNED  # noqa: E402  (the benchmarks' row ledger)


def _load(name):
    with open(os.path.join(RESULTS, name)) as f:
        return json.load(f)


def _rows(md, first_cell):
    """Cells of the Markdown table rows whose first cell is ``first_cell``."""
    out = []
    for ln in md.splitlines():
        cells = [c.strip() for c in ln.strip().strip("|").split("|")]
        if ln.startswith("|") and cells[0] == first_cell:
            out.append(cells)
    return out


def _num(cell):
    m = re.search(r"-?\d+\.\d+", cell.replace("*", ""))
    return None if m is None else float(m.group(0))


# --------------------------------------------------------------------------- the committed tables


def test_every_committed_table_is_its_records_rendered():
    """`benchmarks/reproduce.py --from_committed` would change nothing: each committed table is
    exactly what its committed per-pair records render to."""
    texts = rerender.render_committed(RESULTS, EXTRA_LEARNED)
    assert {"reproduce_faust.md", "robustness.md", "demo.md"} <= set(texts)
    for name, text in texts.items():
        with open(os.path.join(RESULTS, name)) as f:
            assert f.read() == text, f"{name} is stale: run python benchmarks/reproduce.py --from_committed"


def test_reproduce_table_numbers_are_record_means():
    """Independently of dfmjax.reporting: every learned-model cell is the mean of its records
    (rounded as shown), every other measured cell without records says so."""
    md = open(os.path.join(RESULTS, "reproduce_faust.md")).read()
    files = [f for f in rep.LEARNED_RECORD_FILES if os.path.isfile(os.path.join(RESULTS, f))]
    assert files, "no per-pair record of the learned model is committed"
    res = [_load(f) for f in files]
    row = _rows(md, rep.LEARNED)[0]  # the main table (the same-pairs tables follow it)
    header = [c.strip() for c in md.split("| method | source |")[1].splitlines()[0].strip(" |").split("|")]
    cells = dict(zip(["source"] + header, row[1:]))
    want = {"direct raw": ("raw", "per_pair", "direct"), "direct + ZoomOut": ("zoomout", "per_pair", "direct"),
            "symmetric + ZoomOut": ("zoomout", "per_pair", "symmetric"),
            "self-symmetry + ZoomOut": ("zoomout", "per_shape", "self_symmetry")}
    checked = 0
    for col, (stage, key, kind) in want.items():
        have = [r for r in res if r.get(stage) and r[stage].get(key) is not None]
        if not have:
            assert cells[col] == rep.NO_RECORD
            continue
        m = np.mean([p[kind] for p in have[0][stage][key]])
        assert _num(cells[col]) == pytest.approx(m, abs=0.006), (col, cells[col], m)
        checked += 1
    assert checked >= 1
    assert cells["pairs"] == str(len(res[0]["raw"]["per_pair"])) == "380"
    # the further learned rows (shipped WKS model, unsupervised model): the means of their own records
    for name, f in EXTRA_LEARNED:
        if not os.path.isfile(os.path.join(RESULTS, f)):
            assert not _rows(md, name), name
            continue
        res_f = _load(f)
        cells_f = dict(zip(["source"] + header, _rows(md, name)[0][1:]))
        for col, (stage, key, kind) in want.items():
            m = np.mean([p[kind] for p in res_f[stage][key]])
            assert _num(cells_f[col]) == pytest.approx(m, abs=0.006), (name, col, cells_f[col], m)
        assert cells_f["pairs"] == str(len(res_f["raw"]["per_pair"]))
        # machine-readable: the row in reproduce_faust.json's rows, the same means
        jrow = _load("reproduce_faust.json")["rows"][name]
        assert jrow["source"] == "measured" and jrow["records"] == f
        assert jrow["n_pairs"] == len(res_f["raw"]["per_pair"])
        assert jrow["direct_zoomout"] == pytest.approx(np.mean([p["direct"] for p in res_f["zoomout"]["per_pair"]]))
        # a row with the feature read-out: its line below the table, the means of its records
        lines = [ln for ln in md.splitlines() if ln.startswith(f"- {name}: direct ")]
        assert len(lines) == ("readout" in res_f), name
        if lines:
            got = [float(v) for v in re.findall(r"(?:direct|symmetric|self-symmetry) ([0-9.]+)", lines[0])]
            ro = res_f["readout"]
            want_ro = [np.mean([p["direct"] for p in ro["per_pair"]]), np.mean([p["symmetric"] for p in ro["per_pair"]]),
                       np.mean([p["self_symmetry"] for p in ro["per_shape"]])]
            assert got == pytest.approx(want_ro, abs=0.006), (name, got, want_ro)
    summary = _load("reproduce_faust.json")
    items = (summary.get("records") or {}).get("baselines")
    if not items:
        for name in (rep.WKS_ZO, rep.AXIOMATIC, rep.PYFM):
            for r in _rows(md, name):
                assert all(c in (rep.NO_RECORD, "–") for c in r[4:8]), r
        return
    # the baseline rows of the main table: means over their pairs' (and source shapes') records
    by_key = {(it["method"], it["item"]): it["errors"] for it in items}
    lists = {"baselines": summary["pairs"]["baseline_subset"], "pyfm": summary["pairs"]["pyfm_subset"]}
    for name, (method, self_method, which) in rep.BASELINE_SPECS.items():
        plist = [tuple(p) for p in lists[which]]
        cells_b = dict(zip(["source"] + header, _rows(md, name)[0][1:]))
        assert cells_b["pairs"] == str(len(plist)), (name, cells_b["pairs"])
        pair_errs = [by_key[(method, f"{a}__{b}")] for a, b in plist]
        self_errs = [by_key[(self_method, a)] for a in sorted({a for a, _ in plist})] if self_method else []
        for col, errs in (("direct raw", pair_errs), ("direct + ZoomOut", pair_errs),
                          ("symmetric + ZoomOut", pair_errs), ("self-symmetry + ZoomOut", self_errs)):
            key = {"direct raw": "direct_raw", "direct + ZoomOut": "direct_zoomout",
                   "symmetric + ZoomOut": "symmetric_zoomout", "self-symmetry + ZoomOut": "self_symmetry_zoomout"}[col]
            vals = [e[key] for e in errs if key in e]
            if not vals:
                assert cells_b[col] == "–", (name, col, cells_b[col])
                continue
            assert len(vals) == len(errs), (name, col, "some items lack the column")
            assert _num(cells_b[col]) == pytest.approx(np.mean(vals), rel=0.006, abs=0.006), (name, col, cells_b[col])


def test_robustness_table_numbers_are_record_means():
    rob = _load("robustness.json")
    md = open(os.path.join(RESULTS, "robustness.md")).read()
    recs = rob["per_pair"]
    for group in ("clean", "perturbed"):
        g = [r for r in recs if r["group"] == group]
        (row,) = _rows(md, group)
        assert int(row[1]) == len(g)
        for i, (stage, kind) in enumerate((("raw", "direct"), ("zoomout", "direct"), ("raw", "symmetric"),
                                           ("zoomout", "symmetric"))):
            assert float(row[2 + i]) == pytest.approx(np.mean([r[stage][kind] for r in g]), abs=0.006)
    for kind in rob["meta"]["kinds"]:
        g = [r for r in recs if r["kind"] == kind]
        (row,) = _rows(md, kind)[:1]
        assert int(row[1]) == len(g)
        assert float(row[3]) == pytest.approx(np.mean([r["zoomout"]["direct"] for r in g]), abs=0.006)
    for horse in sorted({r["base"] for r in recs}):
        (row,) = _rows(md, horse)
        p = [r for r in recs if r["base"] == horse and r["group"] == "perturbed"]
        d, s = (float(x) for x in row[4].split("/"))
        assert d == pytest.approx(np.mean([r["zoomout"]["direct"] for r in p]), abs=0.006)
        assert s == pytest.approx(np.mean([r["zoomout"]["symmetric"] for r in p]), abs=0.006)


def test_demo_table_numbers_are_record_means():
    demo = _load("demo.json")
    md = open(os.path.join(RESULTS, "demo.md")).read()
    from dfmjax.reporting_demo import DEMO_ROWS

    for label, which, stage in DEMO_ROWS:
        (row,) = _rows(md, label)
        st = ((demo.get("records") or {}).get(which) or {}).get(stage)
        if st is None:
            assert row[1:] == [rep.NO_RECORD] * 3
            continue
        for cell, (key, kind) in zip(row[1:], (("per_pair", "direct"), ("per_pair", "symmetric"),
                                               ("per_shape", "self_symmetry"))):
            m = np.mean([r[kind] for r in st[key]])
            assert float(cell) == pytest.approx(m, rel=0.005), (label, kind)


def test_refinement_ablation_is_its_records_means():
    """refine_ablation.{json,md} and the refinement part of ablation_faust.md: every cell is the
    mean of the committed per-pair records (self-symmetry: over the pairs' source shapes)."""
    ra = _load("refine_ablation.json")
    rec_dir = os.path.join(RESULTS, "refine_ablation.json.records")
    recs = [json.load(open(os.path.join(rec_dir, f))) for f in sorted(os.listdir(rec_dir)) if f.endswith(".json")]
    assert recs and all(r["source"].startswith("tr_reg_07") and r["target"].startswith("tr_reg_07") for r in recs)
    md = open(os.path.join(RESULTS, "ablation_faust.md")).read()
    for v, row in ra["rows"].items():
        assert row["n_pairs"] == len(recs)
        for kind in ("direct", "symmetric"):
            assert row[kind] == pytest.approx(np.mean([r[v][kind] for r in recs]))
        per_shape = {r["source"]: r[v]["self_symmetry"] for r in recs}
        assert row["self_symmetry"] == pytest.approx(np.mean(list(per_shape.values())))
        cells = _rows(md, v)[0]
        assert [_num(c) for c in cells[1:4]] == pytest.approx([row["direct"], row["symmetric"], row["self_symmetry"]],
                                                              abs=0.006)


def test_readme_tables_marked_as_rendered_are_copies():
    """A README table preceded by ``<!-- rendered from benchmarks/results/X -->`` quotes X's
    lines verbatim, so the README cannot drift from the records."""
    readme = open(os.path.join(REPO, "README.md")).read()
    texts = rerender.render_committed(RESULTS, EXTRA_LEARNED)
    marks = list(re.finditer(r"<!-- rendered from benchmarks/results/(\S+) -->\n((?:\|.*\n)+)", readme))
    assert marks, "the README marks no rendered table"
    for m in marks:
        for line in m.group(2).splitlines():
            assert line in texts[m.group(1)].splitlines(), (m.group(1), line)


# --------------------------------------------------------------------------- aggregation logic


def _result(pairs, shapes, raw=True, zoomout=True):
    out = {}
    for stage, ok, off in (("raw", raw, 1.0), ("zoomout", zoomout, 0.0)):
        if ok:
            out[stage] = {"per_pair": [{"source": a, "target": b, "direct": d + off, "symmetric": s + off}
                                       for (a, b), (d, s) in pairs.items()],
                          "per_shape": [{"shape": n, "self_symmetry": v + off} for n, v in shapes.items()]}
    return out


PAIRS = {("a", "b"): (1.0, 2.0), ("b", "a"): (2.0, 4.0), ("a", "c"): (3.0, 6.0)}
SHAPES = {"a": 1.0, "b": 3.0, "c": 5.0}


def test_learned_row_means_restriction_and_preference():
    row, src = rep.learned_row([("full", _result(PAIRS, SHAPES))])
    assert row["direct_zoomout"] == pytest.approx(2.0) and row["direct_raw"] == pytest.approx(3.0)
    assert row["symmetric_zoomout"] == pytest.approx(4.0) and row["self_symmetry_zoomout"] == pytest.approx(3.0)
    assert row["n_pairs"] == 3 and set(src.values()) == {"full"}
    sub, _ = rep.learned_row([("full", _result(PAIRS, SHAPES))], pairs=[("a", "b"), ("a", "c")], shapes={"a"})
    assert sub["direct_zoomout"] == pytest.approx(2.0) and sub["self_symmetry_zoomout"] == pytest.approx(1.0)
    # a raw-only file serves the raw columns; ZoomOut columns stay empty (no record), never invented
    row, src = rep.learned_row([("raw_only", _result(PAIRS, SHAPES, zoomout=False))])
    assert row["direct_raw"] == pytest.approx(3.0) and src["direct_raw"] == "raw_only"
    assert row["direct_zoomout"] is None and src["direct_zoomout"] is None
    # the first result holding a stage wins, per column
    row, src = rep.learned_row([("zo", _result(PAIRS, SHAPES, raw=False)), ("raw", _result(PAIRS, SHAPES))])
    assert src["direct_zoomout"] == "zo" and src["direct_raw"] == "raw"
    # a file that lacks a requested pair is not used for that subset
    row, _ = rep.learned_row([("full", _result(PAIRS, SHAPES))], pairs=[("c", "a")])
    assert row["direct_raw"] is None


def test_target_met_is_at_most_the_paper_figure():
    t = {"direct_raw": 3.1, "direct_zoomout": 1.9, "symmetric_zoomout": 3.0, "self_symmetry_zoomout": 2.6}
    row = {"direct_raw": 3.1, "direct_zoomout": 1.9006, "symmetric_zoomout": 2.5, "self_symmetry_zoomout": None}
    met = rep.target_met(row, t)
    assert met == {"direct_raw": True, "direct_zoomout": False, "symmetric_zoomout": True,
                   "self_symmetry_zoomout": None}
    text = rep.target_summary(row, met, t)
    assert text.startswith("2/3: ")
    assert "direct + ZO no (+0.00)" in text and "direct raw yes" in text
    assert f"self-symmetry + ZO: {rep.NO_RECORD}" in text


def test_baseline_rows_from_items():
    pairs = [("a", "b"), ("b", "a")]
    items = [
        {"method": "axiomatic", "item": "a__b", "errors": {"direct_raw": 10.0, "direct_zoomout": 4.0}},
        {"method": "axiomatic", "item": "b__a", "errors": {"direct_raw": 20.0, "direct_zoomout": 6.0}},
        {"method": "axiomatic_self", "item": "a", "errors": {"self_symmetry_zoomout": 1.0}},
        {"method": "axiomatic_self", "item": "b", "errors": {"self_symmetry_zoomout": 3.0}},
        {"method": "pyfm", "item": "a__b", "errors": {"direct_raw": 8.0}},
    ]
    rows = rep.baseline_rows(items, pairs, [("a", "b")])
    ax = rows[rep.AXIOMATIC]
    assert ax["direct_raw"] == pytest.approx(15.0) and ax["direct_zoomout"] == pytest.approx(5.0)
    assert ax["self_symmetry_zoomout"] == pytest.approx(2.0) and ax["n_pairs"] == 2
    assert ax["n_shapes_self_symmetry"] == 2 and ax["symmetric_zoomout"] is None
    assert rows[rep.PYFM]["direct_raw"] == pytest.approx(8.0) and rows[rep.PYFM]["n_pairs"] == 1
    sub = rep.baseline_rows(items, pairs, [("a", "b")], restrict=[("b", "a")])
    assert rep.PYFM not in sub  # it did not run on that pair: no row there
    assert sub[rep.AXIOMATIC]["direct_raw"] == pytest.approx(20.0)
    assert sub[rep.AXIOMATIC]["self_symmetry_zoomout"] == pytest.approx(3.0)  # the subset's source shapes


def _summary(**kw):
    """A minimal reproduce.py run summary for reproduce_markdown, with ``kw`` on top."""
    return dict(geodesics="exact", command="c", started="s", finished="f", wall_s=1.0,
                training={"reused": False, "train_wall_s": 60.0},
                machine={"platform": "p", "cpu_count": 2, "jax_version": "0", "jax_backend": "cpu"}, **kw)


def test_the_one_command_run_is_its_records_rendered_and_the_main_table_quotes_its_time():
    """The timing run of the whole command (its own ``--out_dir``) re-renders from its own records,
    and the main summary's ``one_command_run`` is that run's total, not a copy that drifted."""
    d = os.path.join(RESULTS, "reproduce_onecommand")
    texts = rerender.render_committed(d, EXTRA_LEARNED)
    with open(os.path.join(d, "reproduce_faust.md")) as f:
        assert f.read() == texts["reproduce_faust.md"]
    with open(os.path.join(RESULTS, "reproduce_faust.json")) as f:
        quoted = json.load(f)["one_command_run"]
    with open(os.path.join(d, "reproduce_faust.json")) as f:
        run = json.load(f)
    assert quoted["compute_s_total"] == run["compute_s_total"] and quoted["finished"] == run["finished"]
    assert run["training"]["reused"] is False  # the command trained, it did not reuse a run


def test_budget_line_follows_the_run_s_time_and_load():
    base = _summary(pairs={"baselines": 0}, rows={})
    table = rep.reproduce_table([("ours.json", _result(PAIRS, SHAPES))], [], [], [], {})

    def line(**kw):
        md = rep.reproduce_markdown(dict(base, **kw), table, "x", {"ours.json": "`ours.json`"})
        return next(ln for ln in md.splitlines() if ln.startswith("CPU budgets"))

    assert "(the reproduction issue) met, 60 min (issue 15) met" in line(compute_s_total=59 * 60.0)
    assert "(the reproduction issue) met, 60 min (issue 15) NOT met" in line(compute_s_total=61 * 60.0)
    assert "NOT met, 60 min (issue 15) NOT met" in line(compute_s_total=91 * 60.0)
    assert "shared" in line(compute_s_total=1.0)  # a run that recorded no load
    quiet = line(compute_s_total=1.0, load_average_1m={"start": 0.04, "end": 1.9})
    assert "load average 0.0 at the start and 1.9 at the end" in quiet and "shared" not in quiet
    one = dict(path="r.json", compute_s_total=50 * 60.0, finished="t")  # the one-command run's conditions
    assert "(conditions not recorded): 50 min (met for 60 min" in line(compute_s_total=1.0, one_command_run=one)
    noted = line(compute_s_total=1.0, one_command_run=dict(one, machine_note="from a warm cache"))
    assert "(from a warm cache): 50 min" in noted and "empty cache" not in noted


def test_reproduce_table_and_markdown_end_to_end():
    learned = [("ours.json", _result(PAIRS, SHAPES))]
    table = rep.reproduce_table(learned, [], [("a", "b")], [], {"on_baseline_subset": [("a", "b")]})
    assert table["rows"][rep.LEARNED]["direct_zoomout"] == pytest.approx(2.0)
    assert table["target_met"]["direct_zoomout"] is False  # 2.0 > 1.9
    assert table["on_baseline_subset"][rep.LEARNED]["direct_zoomout"] == pytest.approx(1.0)
    summary = _summary(pairs={"baselines": 1}, rows=table["rows"], on_baseline_subset=table["on_baseline_subset"])
    md = rep.reproduce_markdown(summary, table, "x", {"ours.json": "`ours.json`"})
    row = _rows(md, rep.LEARNED)[0]
    assert row[3] == "`ours.json`" and row[5].startswith("**2.00**") and row[-1].startswith("1/4: ")
    # a further learned row: its own means and its own target summary
    other = _result({("a", "b"): (0.5, 1.0)}, {"a": 0.5})
    table = rep.reproduce_table(learned, [], [("a", "b")], [], extra_learned=[("Other model", "o.json", other)])
    assert table["rows"]["Other model"]["direct_zoomout"] == pytest.approx(0.5)
    assert table["target_met_by_row"]["Other model"]["direct_zoomout"] is True
    md = rep.reproduce_markdown(summary, table, "x", {"ours.json": "`ours.json`", "o.json": "`o.json`"})
    row = _rows(md, "Other model")[0]
    assert row[3] == "`o.json`" and row[5].startswith("**0.50**") and row[-1].startswith("4/4: ")
    assert _rows(md, rep.LEARNED)[0][-1].startswith("1/4: ")
    # issue 14's targets, one line per learned row, with the margin of each miss
    beyond = [ln for ln in md.split("\n") if ln.startswith("- Other model: ") or ln.startswith(f"- {rep.LEARNED}: ")]
    assert len(beyond) == 2
    assert "direct + ZO no (+0.50)" in beyond[0] and "direct + ZO yes" in beyond[1]


def test_code_key_covers_every_source_file(tmp_path):
    import dfmjax

    src = os.path.dirname(os.path.abspath(dfmjax.__file__))
    dst = tmp_path / "dfmjax"
    def only_sources(folder, names):
        return [n for n in names if n == "__pycache__" or (os.path.isfile(os.path.join(folder, n))
                                                           and not n.endswith(".py"))]

    shutil.copytree(src, dst, ignore=only_sources)
    k0 = rep.code_key(str(dst))
    assert k0 == rep.code_key(src)
    for rel in ("features/kpconv.py", "spectral.py", "batching.py", "datasets.py"):
        with open(dst / rel, "a") as f:
            f.write("\n# changed\n")
        k1 = rep.code_key(str(dst))
        assert k1 != k0, rel
        k0 = k1


def test_refresh_readme_follows_the_rendered_rows():
    texts = {"t.md": "# T\n\n| a | b |\n|---|---|\n| x | 1.00 |\n| y | 2.00 |\n"}
    readme = ("intro\n<!-- rendered from benchmarks/results/t.md -->\n| a | b |\n|---|---|\n| y | 9.99 |\n\nmore\n")
    out = rerender.refresh_readme(readme, texts)
    assert "| y | 2.00 |" in out and "9.99" not in out and out.endswith("\nmore\n")
    assert rerender.refresh_readme(out, texts) == out


def test_unsupervised_ablation_is_the_runs_validation_at_its_step():
    """unsupervised.{json,md}'s loss-term ablation: each row is the validation entry of its run's
    committed history at the ablation step (the full loss: the committed unsupervised run), and
    a term without a run is listed as missing, never filled in."""
    ab = _load("unsupervised.json")["ablation"]
    md = open(os.path.join(RESULTS, "unsupervised.md")).read()
    runs = {"all terms": os.path.join(REPO, ab["reference"])}
    for name in ab["rows"]:
        if name.startswith("without "):
            runs[name] = os.path.join(REPO, "benchmarks", "runs", "faust_unsup_ablation", "without_" + name[8:])
    assert runs["all terms"] and ab["rows"]["all terms"] is not None
    for name, wd in runs.items():
        p = os.path.join(wd, "history.jsonl")
        vals = [r["val"] for r in map(json.loads, open(p)) if r.get("step") == ab["step"] and "val" in r] \
            if os.path.isfile(p) else []
        row, cells = ab["rows"][name], _rows(md, name)[0]
        if not vals:
            assert row is None and cells[1] == "not run" and name[8:] in ab["missing"]
            continue
        assert row == vals[0]
        assert [_num(c) for c in cells[1:4]] == pytest.approx(
            [row["direct"], row["symmetric"], row["self_symmetry"]], abs=0.006)


def _merge(src, out_dir):
    import subprocess
    import sys

    cmd = [sys.executable, os.path.join(REPO, "benchmarks", "reproduce.py"), "--merge_baselines", str(src),
           "--out_dir", str(out_dir)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, timeout=300)


def test_merge_baselines_puts_a_baseline_run_s_records_under_the_committed_table(tmp_path):
    """`reproduce.py --merge_baselines`: the merged table's baseline cells are the means of the
    merged records, the learned rows stay those of their record files,
    and a summary with the learned model in it is refused with one line, leaving the
    committed summary as it was."""
    out = tmp_path / "results"
    out.mkdir()
    for f in ["reproduce_faust.json"] + [f for f in rep.LEARNED_RECORD_FILES + tuple(f for _, f in EXTRA_LEARNED)
                                         if os.path.isfile(os.path.join(RESULTS, f))]:
        shutil.copy(os.path.join(RESULTS, f), out / f)
    dst = json.loads((out / "reproduce_faust.json").read_text())
    b_pairs = p_pairs = dst["pairs"]["pyfm_subset"][:6]  # a run on other pairs than the committed summary's
    items = []
    for i, (a, b) in enumerate(b_pairs):
        items.append({"method": "wks", "item": f"{a}__{b}", "source": a, "target": b,
                      "errors": {"direct_raw": 10.0 + i, "direct_zoomout": 5.0}})
        items.append({"method": "axiomatic", "item": f"{a}__{b}", "source": a, "target": b,
                      "errors": {"direct_raw": 4.0, "direct_zoomout": 2.0 + (i % 2), "symmetric_raw": 6.0,
                                 "symmetric_zoomout": 3.0}})
    for a in sorted({a for a, _ in b_pairs}):
        items.append({"method": "axiomatic_self", "item": a, "source": a, "target": None,
                      "errors": {"self_symmetry_raw": 9.0, "self_symmetry_zoomout": 2.5}})
    for a, b in p_pairs:
        items.append({"method": "pyfm", "item": f"{a}__{b}", "source": a, "target": b,
                      "errors": {"direct_raw": 4.5, "direct_zoomout": 2.25, "symmetric_raw": 7.0,
                                 "symmetric_zoomout": 3.5}})
    for a in sorted({a for a, _ in p_pairs}):
        items.append({"method": "pyfm_self", "item": a, "source": a, "target": None,
                      "errors": {"self_symmetry_raw": 8.0, "self_symmetry_zoomout": 2.75}})
    pairs = dict(dst["pairs"], learned=0, baselines=len(b_pairs), pyfm=len(p_pairs), baseline_subset=b_pairs,
                 pyfm_subset=p_pairs)
    src = dict(dst, pairs=pairs, on_baseline_subset=None, on_pyfm_subset={},
               records={"learned_files": [], "baselines": items}, command="python benchmarks/reproduce.py --nolearned",
               code_key="test", timing={k: dict(v, total_s=1.0) for k, v in dst["timing"].items() if k != "learned_eval_s"})
    src_path = tmp_path / "src.json"
    src_path.write_text(json.dumps(src))

    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(dict(src, pairs=dict(src["pairs"], learned=380))))
    before = (out / "reproduce_faust.json").read_text()
    p = _merge(bad, out)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bad.json" in lines[0] and "--nolearned" in lines[0], p.stderr
    assert (out / "reproduce_faust.json").read_text() == before

    p = _merge(src_path, out)
    assert p.returncode == 0, p.stderr
    merged = json.loads((out / "reproduce_faust.json").read_text())
    assert merged["records"]["baselines"] == items and merged["baseline_run"]["code_key"] == "test"
    assert merged["pairs"]["baseline_subset"] == b_pairs and merged["pairs"]["learned"] == dst["pairs"]["learned"]
    assert merged["timing"]["wks"]["total_s"] == 1.0 and "learned_eval_s" in merged["timing"]
    md = (out / "reproduce_faust.md").read_text()
    header = [c.strip() for c in md.split("| method | source |")[1].splitlines()[0].strip(" |").split("|")]
    n = len(b_pairs)
    want = {rep.WKS_ZO: {"direct raw": 10.0 + (n - 1) / 2, "direct + ZoomOut": 5.0},
            rep.AXIOMATIC: {"direct raw": 4.0, "direct + ZoomOut": 2.0 + (n // 2) / n, "symmetric + ZoomOut": 3.0,
                            "self-symmetry + ZoomOut": 2.5},
            rep.PYFM: {"direct raw": 4.5, "direct + ZoomOut": 2.25, "symmetric + ZoomOut": 3.5,
                       "self-symmetry + ZoomOut": 2.75}}
    for name, cols in want.items():
        cells = dict(zip(["source"] + header, _rows(md, name)[0][1:]))
        assert cells["pairs"] == str(len(b_pairs)), (name, cells["pairs"])
        for col, v in cols.items():
            assert _num(cells[col]) == pytest.approx(v, abs=0.006), (name, col, cells[col], v)
    # the learned row is untouched by the merge: the same cells as in the committed table
    committed = open(os.path.join(RESULTS, "reproduce_faust.md")).read()
    assert _rows(md, rep.LEARNED)[0] == _rows(committed, rep.LEARNED)[0]


def test_convention_400_pools_the_self_pairs_with_the_380_and_refuses_mixed_records():
    """The 400-pair columns are the mean over both records' direct pairs (not a mean of means), and
    a companion that is not all self-pairs, or a main record that already holds one, is refused."""
    def rec(pairs, raw, zo):
        return {"raw": {"per_pair": [{"source": a, "target": b, "direct": v} for (a, b), v in zip(pairs, raw)]},
                "zoomout": {"per_pair": [{"source": a, "target": b, "direct": v} for (a, b), v in zip(pairs, zo)]}}

    main = rec([("a", "b"), ("b", "a"), ("a", "c")], [3.0, 3.0, 6.0], [1.5, 1.5, 3.0])
    selfs = rec([("a", "a")], [0.0], [0.0])
    got = rep.convention_400(main, selfs)
    assert got == {"direct_raw_400": pytest.approx(3.0), "direct_zoomout_400": pytest.approx(1.5), "n_pairs_400": 4}
    with pytest.raises(ValueError, match="self-pairs"):
        rep.convention_400(main, rec([("a", "b")], [1.0], [1.0]))
    with pytest.raises(ValueError, match="self-pairs"):
        rep.convention_400(rec([("a", "a")], [0.0], [0.0]), selfs)
    # the companion must be the same model and settings (where both records name them)
    ck = dict(main, checkpoint="/abs/benchmarks/runs/r/checkpoints/10", refinement={"k_end": 100})
    assert rep.convention_400(ck, dict(selfs, checkpoint="benchmarks/runs/r/checkpoints/10"))["n_pairs_400"] == 4
    for other in ({"checkpoint": "benchmarks/runs/q/checkpoints/10"}, {"refinement": {"k_end": 30}}):
        with pytest.raises(ValueError, match="not the main record"):
            rep.convention_400(ck, dict(selfs, **other))
    assert rep.checkpoint_name("/x/y/benchmarks/runs/r/checkpoints/10") == "benchmarks/runs/r/checkpoints/10"
    assert rep.checkpoint_name("faust") == "faust"
    from dfmjax import pretrained

    assert rep.SHIPPED_DEFAULT == pretrained.DEFAULT  # the shipped flag names the model Matcher.pretrained() loads


def test_committed_rows_with_a_self_pair_companion_carry_both_conventions():
    """Every learned row of the committed reproduce_faust.json whose record has a committed
    self-pair companion holds the 400-pair columns, equal to what its two records give."""
    summary = json.load(open(os.path.join(RESULTS, "reproduce_faust.json")))
    sys.path.insert(0, os.path.join(REPO, "benchmarks"))
    from reproduce_rows import EXTRA_LEARNED

    files = [(rep.LEARNED, f) for f in summary["records"]["learned_files"][:1]] + list(EXTRA_LEARNED)
    checked = 0
    for name, f in files:
        companion = os.path.join(RESULTS, rerender.self_pairs_file(f))
        if not os.path.isfile(companion) or name not in summary["rows"]:
            continue
        want = rep.convention_400(json.load(open(os.path.join(RESULTS, f))), json.load(open(companion)))
        row = summary["rows"][name]
        for col in ("direct_raw_400", "direct_zoomout_400"):
            assert row.get(col) == pytest.approx(want[col], abs=1e-9), (name, col)
        checked += 1
    assert checked >= 2  # the shipped default's row and the committed checkpoint's at least
