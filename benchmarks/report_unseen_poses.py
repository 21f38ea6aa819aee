r"""Render ``benchmarks/results/unseen_poses.{json,md}`` from the committed per-pair records.

  python benchmarks/report_unseen_poses.py

Reads the JSON-lines records that ``experiments/unseen_poses.py`` writes under
``benchmarks/results/unseen_poses/`` (one line per pair or shape, every candidate's error and
label-free energies) and nothing else, so the tables re-render from the records alone:

- the energy ablation on the validation records (which energy chooses best, and how well each
  separates failed maps, error > 8, from good ones: ROC AUC);
- the rows on the test records: each candidate alone, the default path (the candidate that
  :func:`dfmjax.candidates.choose` keeps with today's ``CandidateConfig``, recomputed from the
  recorded energies, so a record's own ``chosen`` field, written by the matcher of its run, is
  not read), and the per-map oracle (the better candidate by the labels: an
  upper bound for any label-free choice); seen-pose against unseen-pose figures;
- the unseen-species rows (TOSCA_animals horses and centaurs) for the model trained on cats,
  dogs and wolves and the one trained on every species.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Dict, List

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from dfmjax.candidates import CandidateConfig, choose, confidence  # noqa: E402
from dfmjax.map_energy import ENERGY_NAMES  # noqa: E402
from dfmjax.reporting import markdown_table  # noqa: E402
from dfmjax.splits import UNSEEN_POSES, faust_pose  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))
RECORDS = os.path.join(HERE, "results", "unseen_poses")
FAILED = 8.0  # x100: a map this far off is a failed map (head to feet), as the issue defines it
NAME = {"direct": "direct_ab", "symmetric": "symmetric_ab", "self_symmetry": "self_a"}
COMMANDS = {
    "faust_val": "python experiments/unseen_poses.py --checkpoint benchmarks/runs/faust_unseen_poses/checkpoints/800 "
                 "--data_root runs/faust_unseen_poses --part val --n_landmarks 500 --max_per_group 8 "
                 "--out benchmarks/results/unseen_poses/faust_val.jsonl",
    "faust_test": "python experiments/unseen_poses.py --checkpoint benchmarks/runs/faust_unseen_poses/checkpoints/800 "
                  "--data_root runs/faust_unseen_poses --part test --n_landmarks 1000 --max_unseen 0 --max_per_group 8 "
                  "--max_self 10 --out benchmarks/results/unseen_poses/faust_test.jsonl",
    "faust_val_2k": "python experiments/unseen_poses.py --checkpoint benchmarks/runs/faust_unseen_poses_2k/checkpoints/2000 "
                    "--data_root runs/faust_unseen_poses --part val --n_landmarks 500 --max_per_group 8 "
                    "--out benchmarks/results/unseen_poses/faust_val_2k.jsonl",
    "faust_test_2k": "python experiments/unseen_poses.py --checkpoint benchmarks/runs/faust_unseen_poses_2k/checkpoints/2000 "
                     "--data_root runs/faust_unseen_poses --part test --n_landmarks 1000 --max_unseen 0 --max_per_group 8 "
                     "--max_self 10 --out benchmarks/results/unseen_poses/faust_test_2k.jsonl",
    "faust_val_deform": "python experiments/unseen_poses.py --checkpoint "
                        "benchmarks/runs/faust_unseen_poses_deform/checkpoints/2000 --data_root runs/faust_unseen_poses "
                        "--part val --n_landmarks 500 --max_per_group 8 "
                        "--out benchmarks/results/unseen_poses/faust_val_deform.jsonl",
    "faust_test_deform": "python experiments/unseen_poses.py --checkpoint "
                         "benchmarks/runs/faust_unseen_poses_deform/checkpoints/2000 --data_root runs/faust_unseen_poses "
                         "--part test --n_landmarks 1000 --max_unseen 0 --max_per_group 8 --max_self 10 "
                         "--out benchmarks/results/unseen_poses/faust_test_deform.jsonl",
    "faust_val_rf": "python experiments/unseen_poses.py --checkpoint "
                    "benchmarks/runs/faust_unseen_poses_rf/checkpoints/2000 --data_root runs/faust_unseen_poses "
                    "--part val --n_landmarks 500 --max_per_group 8 "
                    "--out benchmarks/results/unseen_poses/faust_val_rf.jsonl",
    "faust_test_rf": "python experiments/unseen_poses.py --checkpoint "
                     "benchmarks/runs/faust_unseen_poses_rf/checkpoints/2000 --data_root runs/faust_unseen_poses "
                     "--part test --n_landmarks 1000 --max_unseen 0 --max_per_group 8 --max_self 10 "
                     "--out benchmarks/results/unseen_poses/faust_test_rf.jsonl",
    "tosca_three_species": "python experiments/unseen_poses.py --checkpoint benchmarks/runs/tosca_unseen_species "
                           "--data_root runs/tosca_unseen_species --part test --n_landmarks 1000 "
                           "--out benchmarks/results/unseen_poses/tosca_three_species.jsonl",
    "tosca_every_species": "python experiments/unseen_poses.py --checkpoint benchmarks/runs/tosca_animals_unsup_mirror "
                           "--data_root runs/tosca_unseen_species --part test --n_landmarks 1000 "
                           "--out benchmarks/results/unseen_poses/tosca_every_species.jsonl",
}


def load(name: str) -> List[Dict]:
    path = os.path.join(RECORDS, name + ".jsonl")
    if not os.path.isfile(path):
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def maps_of(records: List[Dict]):
    """``[(record, kind, {candidate: error}, {candidate: energies})]`` for every scored map."""
    out = []
    for r in records:
        for kind, errs in r["errors"].items():
            name = NAME[kind]
            out.append((r, kind, errs, {c: e[name] for c, e in r["energies"].items()}))
    return out


def auc(scores_failed: np.ndarray, scores_good: np.ndarray) -> float:
    """P(a failed map scores higher than a good one), ties counting half (ROC AUC)."""
    f, g = np.asarray(scores_failed, float), np.asarray(scores_good, float)
    if not len(f) or not len(g):
        return float("nan")
    return float(((f[:, None] > g[None, :]).sum() + 0.5 * (f[:, None] == g[None, :]).sum()) / (len(f) * len(g)))


def default_candidates() -> tuple:
    """The candidates of the default path: the network's refined map and today's axiomatic ones.
    Records may hold more (``axiomatic_guided``, a lever's ``network_<lever>``); rules that are
    not told otherwise choose among these only."""
    return ("network",) + tuple(CandidateConfig().axiomatic)


def pick(errs: Dict, energies: Dict, rule: str, cands: tuple = ()) -> float:
    """The error of the map a rule keeps: a candidate's name, ``oracle`` (the better of
    ``cands`` by the labels), ``default`` (the matcher's rule, :func:`dfmjax.candidates.choose`
    with the default config, over ``cands``), or ``energy:<name>`` (the lowest of that energy
    over ``cands``, no margin). ``cands`` defaults to :func:`default_candidates`."""
    cands = tuple(cands) or default_candidates()
    if rule == "oracle":
        return min(errs[c] for c in cands)
    if rule == "default":
        cfg = CandidateConfig()
        return errs[choose({c: energies[c][cfg.energy] for c in cands}, cfg.margin)]
    if rule.startswith("energy:"):
        e = rule.split(":", 1)[1]
        return errs[min(cands, key=lambda c: (energies[c][e], cands.index(c)))]
    return errs[rule]


def is_unseen(r: Dict) -> bool:
    """A pair or shape that involves a pose never trained on (FAUST_r names)."""
    return r["group"] in ("unseen", "cross") or (r["group"] == "self" and faust_pose(r["source"]) in UNSEEN_POSES)


def summary(records: List[Dict], rule: str, cands: tuple = ()) -> Dict:
    """Means (x100) of the kept maps: ``seen`` / ``unseen`` for FAUST_r, ``all`` otherwise."""
    groups = {"seen": [], "unseen": []}
    faust = all(r["source"].startswith("tr_reg_") for r in records)
    for r, kind, errs, en in maps_of(records):
        g = ("unseen" if is_unseen(r) else "seen") if faust else "unseen"
        groups[g].append((kind, pick(errs, en, rule, cands), r))
    out = {}
    for g, rows in groups.items():
        if not rows:
            continue
        d = {k: float(np.mean([e for kk, e, _ in rows if kk == k])) for k in NAME if any(kk == k for kk, _, _ in rows)}
        d["max_pair_direct"] = float(max(e for kk, e, _ in rows if kk == "direct"))
        d["n_failed"] = int(sum(e > FAILED for _, e, _ in rows))
        d["n_pairs"] = int(sum(kk == "direct" for kk, _, _ in rows))
        out[g] = d
    return out


def energy_ablation(records: List[Dict]) -> Dict:
    """For each energy: the kept maps' means when it chooses, and its AUC over every candidate map."""
    out = {}
    all_maps = maps_of(records)
    cands = default_candidates()
    for e in ENERGY_NAMES:
        if any(not np.isfinite(en[c][e]) for _, _, _, en in all_maps for c in cands):
            continue
        s = summary(records, f"energy:{e}")
        failed = [en[c][e] for _, _, errs, en in all_maps for c in cands if errs[c] > FAILED]
        good = [en[c][e] for _, _, errs, en in all_maps for c in cands if errs[c] <= FAILED]
        out[e] = {"summary": s, "auc": auc(failed, good), "n_failed": len(failed), "n_good": len(good)}
    return out


def confidence_figures(records: List[Dict], cfg: CandidateConfig) -> Dict:
    """AUC of (1 - confidence) for failed against good maps, over every candidate map and over
    the returned maps, and the error of the maps it flags (confidence below ``warn_below``)."""
    every, returned = ([], []), ([], [])
    flagged = []
    cands = default_candidates()
    for r, kind, errs, en in maps_of(records):
        for c in cands:
            conf = confidence(en[c][cfg.energy], cfg)
            every[errs[c] <= FAILED].append(1 - conf)
        c = choose({x: en[x][cfg.energy] for x in cands}, cfg.margin)
        conf = confidence(en[c][cfg.energy], cfg)
        returned[errs[c] <= FAILED].append(1 - conf)
        if conf < cfg.warn_below:
            flagged.append(errs[c])
    return {"auc_every_candidate": auc(*every), "n_failed_candidates": len(every[0]), "n_good_candidates": len(every[1]),
            "auc_returned": auc(*returned), "n_failed_returned": len(returned[0]),
            "n_flagged_returned": len(flagged), "mean_error_flagged": float(np.mean(flagged)) if flagged else None}


def test_row(records: List[Dict], rule: str, default: bool, command: str):
    """``(JSON row, markdown cells)`` of one leave-pose-out test row: seen and unseen means of the
    maps ``rule`` keeps (:func:`pick`), the worst unseen pair, the failed maps, unseen / seen."""
    s = summary(records, rule)
    seen, unseen = s.get("seen", {}), s.get("unseen", {})
    ratio = {k: (unseen[k] / seen[k] if seen.get(k) and unseen.get(k) else None) for k in NAME}
    row = {"default": default, "seen": {k: seen.get(k) for k in NAME},
           "unseen": {**{k: unseen.get(k) for k in NAME}, "max_pair_direct": unseen.get("max_pair_direct")},
           "n_pairs_unseen": unseen.get("n_pairs"), "n_failed_unseen": unseen.get("n_failed"), "command": command,
           "unseen_over_seen": ratio}
    cells = [*(fmt(seen.get(k)) for k in NAME), *(fmt(unseen.get(k)) for k in NAME),
             fmt(unseen.get("max_pair_direct")), fmt(unseen.get("n_failed")), " / ".join(fmt(ratio[k]) for k in NAME)]
    return row, cells


def on_common_jobs(named: Dict[str, List[Dict]]) -> Dict[str, Dict]:
    """``{label: summary of the default path}`` of each record list, on the jobs every list holds
    (a like-for-like validation comparison)."""
    common = set.intersection(*({(r["source"], r["target"]) for r in recs} for recs in named.values()))
    return {k: summary([r for r in recs if (r["source"], r["target"]) in common], "default") for k, recs in named.items()}


def test_table(records: List[Dict], rows_rules, command: str, res: Dict) -> List[str]:
    """Markdown lines of a test table, one row per ``(row name, rule)``, each also put in ``res["rows"]``."""
    rows = []
    for name, rule in rows_rules:
        res["rows"][name], cells = test_row(records, rule, False, command)
        rows.append([name, *cells])
    return markdown_table(["row (test)", *TEST_HEADS], rows).splitlines() + [""]


TEST_HEADS = ["seen direct", "seen symmetric", "seen self", "unseen direct", "unseen symmetric", "unseen self",
              "unseen max direct", "unseen failed maps", "unseen / seen"]


def load_levers() -> Dict[str, List[Dict]]:
    """``{file stem: records}`` of ``unseen_poses/levers/*.jsonl`` (``experiments/unseen_poses.py --lever``)."""
    folder = os.path.join(RECORDS, "levers")
    names = sorted(f[:-len(".jsonl")] for f in os.listdir(folder) if f.endswith(".jsonl")) if os.path.isdir(folder) else []
    return {n: load(os.path.join("levers", n)) for n in names}


def lever_rows(records: List[Dict]) -> List[tuple]:
    """``[(label, summary)]``: the network with and without the lever, and the default path's
    choice without it, with it as one more candidate, and with it in the network's place."""
    lever = records[0]["lever"]["name"]
    adapted = f"network_{lever}"
    base = default_candidates()
    return [("network (no lever)", summary(records, "network")),
            (f"network after {lever}", summary(records, adapted)),
            ("default path (no lever)", summary(records, "default", base)),
            (f"default path + {lever} as a candidate", summary(records, "default", base + (adapted,))),
            (f"default path, {lever} in the network's place",
             summary(records, "default", (adapted,) + tuple(c for c in base if c != "network")))]


def fmt(v):
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else (f"{v:.2f}" if isinstance(v, float) else str(v))


def main():
    cfg = CandidateConfig()
    val, test = load("faust_val"), load("faust_test")
    tosca3, tosca_all = load("tosca_three_species"), load("tosca_every_species")
    res = {"rows": {}, "failed_threshold": FAILED, "candidates": cfg.record()}
    md = ["# Unseen poses and species: candidate maps and their label-free choice", "",
          "Rendered by `python benchmarks/report_unseen_poses.py` from the per-pair records in "
          "`benchmarks/results/unseen_poses/` (written by `experiments/unseen_poses.py`). Errors x100, exact "
          "geodesics on a fixed subset of template rows (validation 500, test 1,000; "
          "`dfmjax.datasets.landmark_subset`, seed 0). A map is *failed* above 8.", ""]
    if val:
        abl = energy_ablation(val)
        res["validation_energy_ablation"] = abl
        md += ["## Which energy chooses (validation: subject 7, tr_reg_070-079)", "",
               f"{len(val)} records. Each row keeps per map the candidate (network, axiomatic) of lower energy; AUC: "
               "how well the energy separates failed from good maps over every candidate map.", ""]
        rows = []
        for e, d in abl.items():
            s = d["summary"]
            rows.append([e, *(fmt(s.get(g, {}).get(k)) for g in ("seen", "unseen") for k in NAME),
                         fmt(s.get("unseen", {}).get("max_pair_direct")), fmt(d["auc"])])
        for rule in ("default", "network", "axiomatic", "oracle"):
            s = summary(val, rule)
            label = f"default: {cfg.energy}, margin {cfg.margin}" if rule == "default" else f"({rule})"
            rows.append([label, *(fmt(s.get(g, {}).get(k)) for g in ("seen", "unseen") for k in NAME),
                         fmt(s.get("unseen", {}).get("max_pair_direct")), "–"])
        md += markdown_table(["chooser", "seen direct", "seen symmetric", "seen self", "unseen direct",
                              "unseen symmetric", "unseen self", "unseen max direct", "AUC"], rows).splitlines() + [""]
    levers = {n: r for n, r in load_levers().items() if r}
    for part, title, intro in (
            ("val", "Test-time levers (validation records, before any test read)",
             "`experiments/unseen_poses.py --lever tta` adapts the network on each pair alone with the unsupervised "
             "loss (weights restored between pairs), `--lever collection` once on every validation shape; the other "
             "candidates are the same jobs' records without the lever. Seconds: the adaptation per pair (collection: "
             "once for all)."),
            ("test", "The lever chosen on validation, read once on a test split",
             "Collection adaptation (200 steps, lr 1e-4, chosen above) on every test shape of the split, no label read; "
             "the rows without it are the split's records above.")):
        chosen = {n: r for n, r in levers.items() if (n.startswith("faust_val")) == (part == "val")}
        if not chosen:
            continue
        res.setdefault("levers", {})[part] = {}
        md += [f"## {title}", "", intro, ""]
        tables = {}  # columns -> rows: a FAUST_r file has seen and unseen columns, a TOSCA one unseen only
        for n, recs in chosen.items():
            lv = recs[0]["lever"]
            summaries = lever_rows(recs)
            res["levers"][part][n] = {"lever": lv, "n_records": len(recs),
                                      "adapt_s_mean": float(np.mean([r["adapt_s"] for r in recs])),
                                      "rows": dict(summaries)}
            cols = tuple(g for g in ("seen", "unseen") if any(g in sm for _, sm in summaries))
            for label, sm in summaries:
                tables.setdefault(cols, []).append(
                    [f"{n}: {lv['name']}, {lv['steps']} steps, lr {lv['lr']:g} ({len(recs)} jobs)", label,
                     *(fmt(sm.get(g, {}).get(k)) for g in cols for k in NAME),
                     fmt(sm.get("unseen", {}).get("max_pair_direct")),
                     str(sum(sm.get(g, {}).get("n_failed", 0) for g in ("seen", "unseen"))),
                     fmt(float(np.mean([r["adapt_s"] for r in recs])))])
        for cols, rows in tables.items():
            heads = [f"{g} {k.replace('_', '-')}" if len(cols) > 1 else k.replace("_", "-") for g in cols for k in NAME]
            md += markdown_table(["records", "maps", *heads, "max direct", "failed maps", "adapt s"],
                                 rows).splitlines() + [""]
    if test:
        step = 800
        n_groups = {g: sum(r["group"] == g for r in test) for g in ("unseen", "cross", "seen", "self")}
        md += ["## Leave-pose-out test (subjects 8-9, tr_reg_080-099)", "",
               f"Model: `benchmarks/runs/faust_unseen_poses` (poses 0-6 of subjects 0-6 only), step {step}. "
               f"Pairs: {n_groups['unseen']} among the unseen-pose shapes, {n_groups['cross']} seen <-> unseen, "
               f"{n_groups['seen']} seen-pose pairs; {n_groups['self']} self-symmetries. *unseen* = every pair or "
               "shape that involves a pose never trained on.", ""]
        rows = []
        for name, rule, default in (("network (guided refinement)", "network", False),
                                    ("axiomatic (WKS + orientation term, ZoomOut)", "axiomatic", False),
                                    (f"default path: per map {cfg.energy} with margin {cfg.margin}", "chosen", True),
                                    ("oracle (the better candidate by the labels)", "oracle", False)):
            res["rows"][name], cells = test_row(test, "default" if rule == "chosen" else rule, default,
                                                COMMANDS["faust_test"])
            rows.append([name + (" **(default)**" if default else ""), *cells])
        md += markdown_table(["row", *TEST_HEADS], rows).splitlines() + [""]
    val2k, test2k = load("faust_val_2k"), load("faust_test_2k")
    if val2k:
        md += ["## The leave-pose-out model at the recipe's 2,000 steps", "",
               "The same run trained on from step 800 to 2,000 (`benchmarks/runs/faust_unseen_poses_2k`). The step is "
               "chosen on validation (the default path's unseen-pose direct error, on the validation jobs both steps' "
               "records hold); the test is read for the chosen step only.", ""]
        both = on_common_jobs({800: val, 2000: val2k})
        chosen_step = min(both, key=lambda st: both[st].get("unseen", {}).get("direct", float("inf")))
        res["validation_step_choice"] = {"by": "default path, unseen direct", "chosen": chosen_step,
                                         "summaries": {str(k): v for k, v in both.items()}}
        md += markdown_table(["step (validation)", "unseen direct", "unseen symmetric", "unseen max direct", "chosen"],
                             [[str(st), fmt(sm.get("unseen", {}).get("direct")), fmt(sm.get("unseen", {}).get("symmetric")),
                               fmt(sm.get("unseen", {}).get("max_pair_direct")), "yes" if st == chosen_step else ""]
                              for st, sm in both.items()]).splitlines() + [""]
        if test2k:
            md += test_table(test2k, (("network (guided refinement), step 2000", "network"),
                                      ("default path, step 2000", "default")), COMMANDS["faust_test_2k"], res)
    trained = [(label, load(f"faust_val_{stem}"), load(f"faust_test_{stem}"), stem)
               for label, stem in (("deformation augmentation", "deform"), ("larger receptive field", "rf"))]
    trained = [t for t in trained if t[1]]
    if val2k and trained:
        md += ["## Training levers", "",
               "The same recipe and 2,000 steps with one change each, against the run without it at the same step: "
               "*deformation augmentation* adds 4 randomly deformed copies of each fitting shape "
               "(`faust_unseen_poses_deform.py`, `dfmjax.deform`: a low-frequency eigenfunction displacement and two "
               "local scalings, mean edge strain 0.11; `benchmarks/runs/faust_unseen_poses_deform`); a *larger "
               "receptive field* starts DiffusionNet's diffusion times over (1e-4, 1.0) instead of (1e-4, 0.1) at unit "
               "area (`faust_unseen_poses_rf.py`, `benchmarks/runs/faust_unseen_poses_rf`). Chosen on validation by "
               "the default path's unseen-pose direct error on the jobs every record holds; the test is read for a "
               "lever only if it is chosen.", ""]
        both = on_common_jobs({"no lever": val2k, **{label: v for label, v, _, _ in trained}})
        kept = min(both, key=lambda k: both[k].get("unseen", {}).get("direct", float("inf")))
        res["training_lever_choice"] = {"by": "default path, unseen direct (validation)", "chosen": kept,
                                        "summaries": both}
        md += markdown_table(["training (validation, default path)", "seen direct", "seen symmetric", "seen self",
                              "unseen direct", "unseen symmetric", "unseen self", "unseen max direct", "chosen"],
                             [[k, *(fmt(sm.get(g, {}).get(n)) for g in ("seen", "unseen") for n in NAME),
                               fmt(sm.get("unseen", {}).get("max_pair_direct")), "yes" if k == kept else ""]
                              for k, sm in both.items()]).splitlines() + [""]
        for label, _, test_recs, stem in trained:
            if test_recs:
                md += test_table(test_recs, ((f"network (guided refinement), {label}", "network"),
                                             (f"default path, {label}", "default")),
                                 COMMANDS[f"faust_test_{stem}"], res)
    dev = val + test + tosca3
    if dev:
        conf = confidence_figures(dev, cfg)
        res["confidence"] = conf
        res["confidence_auc"] = conf["auc_every_candidate"]
        md += ["## Confidence (the development records together: FAUST_r validation and test, TOSCA unseen species)", "",
               f"`MatchResult.confidence` = 1 / (1 + (E / {cfg.scale})^(1/{cfg.width})), E the map's {cfg.energy} "
               f"energy; a map below {cfg.warn_below} is flagged.", "",
               *markdown_table(["", "value"], [
                   ["AUC, failed vs good, every candidate map", fmt(conf["auc_every_candidate"])],
                   ["failed / good candidate maps", f"{conf['n_failed_candidates']} / {conf['n_good_candidates']}"],
                   ["AUC over the returned maps", fmt(conf["auc_returned"])],
                   ["failed returned maps", str(conf["n_failed_returned"])],
                   ["returned maps flagged / their mean error", f"{conf['n_flagged_returned']} / "
                                                                 f"{fmt(conf['mean_error_flagged'])}"]]).splitlines(), ""]
    if tosca3 or tosca_all:
        md += ["## Leave-species-out (TOSCA_animals: horses and centaurs)", "",
               "The unsupervised mirror-branch recipe (`tosca_animals_unsup_mirror.py`) trained on cats, dogs and "
               "wolves only (`tosca_unseen_species.py`) against the same recipe on every species; the 9 listed "
               "horse and centaur test pairs and the 7 test shapes' self-symmetries.", ""]
        rows = []
        res["unseen_species"] = {}
        for label, recs in (("trained on cats, dogs, wolves", tosca3), ("trained on every species", tosca_all)):
            if not recs:
                continue
            for rule in ("network", "axiomatic", "chosen"):
                s = summary(recs, "default" if rule == "chosen" else rule)["unseen"]
                res["unseen_species"][f"{label} / {rule}"] = dict(s, command=COMMANDS[
                    "tosca_three_species" if recs is tosca3 else "tosca_every_species"])
                rows.append([label, "default path" if rule == "chosen" else rule,
                             *(fmt(s.get(k)) for k in NAME), fmt(s["max_pair_direct"])])
        md += markdown_table(["model", "maps", "direct", "symmetric", "self", "max direct"], rows).splitlines() + [""]
    out = os.path.join(HERE, "results", "unseen_poses")
    with open(out + ".json", "w") as f:
        json.dump(res, f, indent=1)
    with open(out + ".md", "w") as f:
        f.write("\n".join(md) + "\n")
    print(f"wrote {out}.json and {out}.md")


if __name__ == "__main__":
    main()
