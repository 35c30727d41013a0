"""dmc report: tables, figures and the HTML page from fake run records (no training)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from dmc.cli import main
from dmc.errors import DmcError
from dmc.experiments.figures import _curve_stats
from dmc.experiments.report import load_records, summarize, write_report

HOP, ANT, WALK, HOP_K = "hopper-gravity-m-m", "ant-gravity-mr-e", "walker2d-gravity-m-me", "hopper-kinematic-me-m"
# (task, algo) -> last scores of seeds 0, 1, 2; best = last + BONUS[algo]
LAST = {(HOP, "iql"): [10, 20, 30], (HOP, "dmc"): [40, 50, 60],
        (ANT, "iql"): [30, 30, 30], (ANT, "dmc"): [10, 20, 30],
        (WALK, "dmc"): [1, 2, 3], (HOP_K, "dmc"): [5, 5, 5]}
BONUS = {"iql": 5, "dmc": 20}
HIST = {"edges": [0.0, 0.5, 1.0], "source": [30, 10], "synthetic": [5, 15], "label": "k-NN score w (Eq. 9)"}


def rec(task, algo, seed, last, best=None, profile="cpu", **extra):
    return {"task": task, "algo": algo, "seed": seed, "profile": profile, "physics": "mujoco210",
            "normalized_score": {"last": last, "best": last + BONUS.get(algo, 0) if best is None else best},
            "curve": [{"step": s, "normalized": last * s / 200, "return_mean": 0.0} for s in (100, 200)], **extra}


def jsonl(path: Path, rows, torn: str | None = None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + (torn or ""))
    return path


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A sweep folder (results.jsonl for seeds 0-1 with a failed line and a torn tail, run folders for
    seed 2), an older file the sweep overrides, a demo-profile sweep and an estimator file."""
    root = tmp_path_factory.mktemp("store")
    sweep = root / "sweep"
    lines = [rec(t, a, s, v[s], **({"score_histograms": HIST} if (t, a, s) == (HOP, "dmc", 1) else {}))
             for (t, a), v in LAST.items() for s in (0, 1)]
    lines.insert(1, {"status": "failed", "run": "x", "task": HOP, "algo": "iql", "seed": 7, "profile": "cpu",
                     "error": "Traceback ...\nRuntimeError: out of memory"})
    lines.append({"status": "failed", "task": HOP, "algo": "dmc", "seed": 2, "profile": "cpu", "error": "boom"})
    jsonl(sweep / "results.jsonl", lines, torn='{"task": "hopper-gravity-m-m", "algo": "iq')
    for (t, a), v in LAST.items():
        run = sweep / f"{t}-{a}-cpu-s2"
        run.mkdir()
        (run / "result.json").write_text(json.dumps(rec(t, a, 2, v[2]), indent=2))
        jsonl(run / "metrics.jsonl", [{"step": 100, "normalized": 1.0, "return_mean": 3.0}])  # not a run record
    old = jsonl(root / "old.jsonl", [rec(HOP, "dmc", 0, 999.0)])
    demo = jsonl(root / "demo" / "results.jsonl",
                 [rec(HOP, "dmc", 0, 77.0, profile="demo"), rec(HOP, "iql", 0, 1.0, profile="demo"),
                  rec(HOP, "iql", 1, 3.0, profile="demo")])
    est = root / "estimators.json"
    est.write_text(json.dumps({"kind": "estimator-oracle", "rows": [
        {"estimator": "knn", "spearman": 0.612, "auroc": 0.811, "domain": "hopper-gravity", "used_by": ["dmc"]},
        {"estimator": "classifier", "spearman": 0.123, "auroc": 0.55, "domain": "hopper-gravity"}]}))
    written = write_report([old, sweep, demo, est], root / "report")
    return {"root": root, "sweep": sweep, "old": old, "demo": demo, "est": est, "written": written}


def md_table(md: str, heading: str) -> list[list[str]]:
    """The rows (cells stripped) of the Markdown table under ``heading``."""
    block = md.split(heading + "\n", 1)[1].split("\n### ", 1)[0].split("\n## ", 1)[0]
    rows = [line for line in block.splitlines() if line.startswith("|")]
    return [[c.strip() for c in r.strip("|").split("|")] for r in rows if not r.startswith("|---")]


def csv_rows(store) -> dict:
    with open(store["written"]["csv"]) as f:
        return {(r["profile"], r["task"], r["algo"]): r for r in csv.DictReader(f)}


def test_csv_means_stds_and_seeds(store):
    rows = csv_rows(store)
    r = rows["cpu", HOP, "iql"]
    assert r["n_seeds"] == "3" and r["seeds"] == "0;1;2" and r["shift"] == "gravity"
    assert float(r["last_mean"]) == pytest.approx(20.0)
    assert float(r["last_std"]) == pytest.approx(np.std([10, 20, 30]))  # population std, ddof=0
    assert float(r["best_mean"]) == pytest.approx(25.0)
    assert float(rows["cpu", ANT, "dmc"]["best_mean"]) == pytest.approx(40.0)
    assert float(rows["cpu", ANT, "iql"]["last_std"]) == 0.0
    # the sweep (a later argument) overrides old.jsonl's 999 for seed 0
    assert float(rows["cpu", HOP, "dmc"]["last_mean"]) == pytest.approx(50.0)
    # profiles are separate rows: the demo scores do not leak into cpu
    assert float(rows["demo", HOP, "dmc"]["last_mean"]) == 77.0 and rows["demo", HOP, "iql"]["n_seeds"] == "2"
    assert len(rows) == len(LAST) + 2


def test_later_files_override_earlier_ones(store):
    runs, _, _, _ = load_records([store["sweep"], store["old"]])  # now old.jsonl comes last
    hop = [r for r in runs if (r["task"], r["algo"], r["seed"]) == (HOP, "dmc", 0)]
    assert len(hop) == 1 and hop[0]["normalized_score"]["last"] == 999.0
    assert [r for r in summarize(runs) if (r["task"], r["algo"]) == (HOP, "dmc")][0]["last_mean"] == \
        pytest.approx((999 + 50 + 60) / 3)


def test_failed_runs_and_torn_line(store):
    runs, estimators, failed, skipped = load_records([store["sweep"]])
    results = store["sweep"] / "results.jsonl"
    n_lines = len(results.read_text().split("\n"))
    assert skipped == [{"from": f"{results}:{n_lines}", "reason": "torn final line (a run killed mid-write?)"}]
    assert store["written"]["skipped"] == skipped
    assert len(runs) == 3 * len(LAST) and estimators == []
    # seed 2's failure is cleared by its result.json; seed 7's stays and is not a run
    assert [(f["task"], f["algo"], f["seed"]) for f in failed] == [(HOP, "iql", 7)]
    assert not any(r["seed"] == 7 for r in runs)
    md = Path(store["written"]["md"]).read_text()
    assert "## Failed runs (1)" in md and "1 failed run skipped" in md
    failed_rows = md_table(md, "## Failed runs (1)")
    assert failed_rows[1][:4] == [HOP, "iql", "cpu", "7"] and "out of memory" in failed_rows[1][4]


def test_markdown_layout_bold_and_totals(store):
    md = Path(store["written"]["md"]).read_text()
    rows = md_table(md, "### Profile cpu: gravity shift, last evaluation")
    assert rows[0] == ["Source", "Target", "IQL", "DmC"]
    assert [r[:2] for r in rows[1:]] == [["Ant-mr", "e"], ["Hopp-m", "m"], ["Walker-m", "me"], ["Total Score¹", ""]]
    assert rows[1][2:] == ["**30.0±0.0**", "20.0±8.2"]  # IQL wins Ant-mr-e at the last evaluation
    assert rows[2][2:] == ["20.0±8.2", "**50.0±8.2**"]
    assert rows[3][2:] == ["–", "**2.0±0.8**"]
    assert rows[4][2:] == ["50.0", "**70.0**"]  # Walker (DmC only) is left out of the totals
    assert "over the 2 of 3 tasks where every algorithm shown has a result" in md
    assert "population std (ddof=0)" in md and "over 3 seeds" in md
    best = md_table(md, "### Profile cpu: gravity shift, best evaluation (the paper's metric: mean over seeds of each seed's best)")
    assert best[1][2:] == ["35.0±0.0", "**40.0±8.2**"]  # DmC wins Ant-mr-e at the best evaluation
    assert best[4][2:] == ["60.0", "**110.0**"]
    kin = md_table(md, "### Profile cpu: kinematic shift, last evaluation")
    assert kin[0] == ["Source", "Target", "DmC"] and kin[1] == ["Hopp-me", "m", "**5.0±0.0**"]


def test_profiles_are_separate_sections_with_seed_counts(store):
    md = Path(store["written"]["md"]).read_text()
    assert md.index("## Profile cpu") < md.index("## Profile demo")
    demo = md_table(md, "### Profile demo: gravity shift, last evaluation")
    assert demo[1] == ["Hopp-m", "m", "2.0±1.0 (n=2)", "**77.0±0.0 (n=1)**"]  # seed counts differ: shown
    assert "(n=" not in md.split("## Profile demo")[0]  # cpu cells all have 3 seeds: not shown


def test_latex_tables(store):
    tex = Path(store["written"]["tex"]).read_text()
    assert tex.count("\\begin{tabular}") == 6  # cpu: gravity, kinematic; demo: gravity; × last, best
    for cmd in ("\\toprule", "\\midrule", "\\bottomrule"):
        assert cmd in tex
    gravity_last = tex.split("\\label{tab:cpu-gravity-last}")[1].split("\\end{tabular}")[0]
    assert "Hopp-m & m & 20.0$\\pm$8.2 & \\textbf{50.0$\\pm$8.2} \\\\" in gravity_last
    assert "Ant-mr & e & \\textbf{30.0$\\pm$0.0} & 20.0$\\pm$8.2 \\\\" in gravity_last
    assert "Total Score &  & 50.0 & \\textbf{70.0} \\\\ \\bottomrule" in gravity_last
    assert "Walker-m & me & -- & \\textbf{2.0$\\pm$0.8} \\\\" in gravity_last


def test_figures_and_html(store):
    w, out = store["written"], store["root"] / "report"
    figs = [Path(f) for f in w["figures"]]
    names = {f.name for f in figs}
    assert {f"cpu-{HOP}-curves.png", f"cpu-{HOP}-dmc-hist.png", "cpu-gravity-totals.png", "demo-gravity-totals.png",
            "estimators-hopper-gravity.png"} <= names
    assert f"cpu-{HOP}-iql-hist.png" not in names  # no histograms in the iql records: skipped
    assert all(f.stat().st_size > 1000 and f.read_bytes()[:4] == b"\x89PNG" for f in figs)
    page = Path(w["html"]).read_text()
    for f in figs:
        assert f'src="{f.relative_to(out).as_posix()}"' in page
    assert "<b>50.0±8.2</b>" in page and "http" not in page  # tables inline, no external assets
    assert not list(out.rglob(".*.tmp"))  # atomic writes left no temp files


def test_estimator_rows_in_markdown(store):
    md = Path(store["written"]["md"]).read_text()
    rows = md_table(md, "## Gap estimators vs the simulator oracle")
    assert rows[0][:4] == ["Domain", "Estimator", "Spearman", "AUROC"]
    assert ["hopper-gravity", "knn", "0.612", "0.811", "dmc", "", ""] in rows
    _, est, _, _ = load_records(store["est"])
    assert [r["estimator"] for r in est] == ["knn", "classifier"]
    bare = store["root"] / "bare.json"  # the other accepted form: a top-level list of rows
    bare.write_text(json.dumps([{"estimator": "knn", "spearman": 0.1, "auroc": 0.6, "domain": "ant-gravity"}]))
    assert load_records(bare)[1][0]["domain"] == "ant-gravity"


def test_bad_input_errors(tmp_path):
    bad = tmp_path / "runs" / "x" / "result.json"
    bad.parent.mkdir(parents=True)
    bad.write_text("{not json")
    with pytest.raises(DmcError, match=r"no run records .*skipped:\n  .*result\.json: invalid JSON at line 1"):
        load_records([tmp_path / "runs"])  # nothing left to report: the error says why
    mid = jsonl(tmp_path / "mid.jsonl", [rec(HOP, "iql", 0, 1.0)], torn="oops\n" + json.dumps(rec(HOP, "iql", 1, 1.0)))
    runs, _, _, skipped = load_records(mid)  # a corrupt line costs that line only
    assert sorted(r["seed"] for r in runs) == [0, 1]
    assert [(s["from"], s["reason"].split(" (")[0]) for s in skipped] == [(f"{mid}:2", "invalid JSON")]
    with pytest.raises(DmcError, match="nowhere.json: no such file"):
        load_records([tmp_path / "nowhere.json"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(DmcError, match="no run records or estimator rows in .*empty"):
        load_records([tmp_path / "empty"])
    other = tmp_path / "config.json"
    other.write_text('{"lr": 0.1}')
    with pytest.raises(DmcError, match="config.json: neither a run record"):
        load_records(other)
    assert load_records([other, mid])[3][0] == {"from": str(other), "reason": "neither a run record (keys task, algo, "
                                                 "seed, normalized_score.last/best) nor estimator rows (keys "
                                                 "estimator, spearman, auroc, domain)"}


def test_curve_mean_groups_by_step():
    steps, mean, std = _curve_stats([{"curve": [{"step": 1, "normalized": 2.0}, {"step": 2, "normalized": 4.0}]},
                                     {"curve": [{"step": 1, "normalized": 4.0}]}])  # a seed cut short
    assert steps.tolist() == [1, 2] and mean.tolist() == [3.0, 4.0] and std.tolist() == [1.0, 0.0]


def test_cli_report(tmp_path, capsys):
    jsonl(tmp_path / "s" / "results.jsonl", [rec(HOP, "iql", 0, 10.0), rec(HOP, "dmc", 0, 30.0)])
    out = tmp_path / "rep"
    assert main(["report", str(tmp_path / "s"), "--out", str(out)]) == 0
    printed = capsys.readouterr().out.split()
    assert printed[:6] == [str(out / n) for n in (
        "results.csv", "aggregate.csv", "pairwise.csv", "results.md", "results.tex", "index.html")]
    assert all(Path(p).exists() for p in printed) and any(p.endswith("-curves.png") for p in printed)
    assert "**30.0±0.0**" in (out / "results.md").read_text()
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert "missing: no such file or folder" in capsys.readouterr().err


def test_the_committed_paper_tables_add_up_to_the_papers_totals():
    from dmc.experiments.report import paper_tables

    tables = paper_tables()
    assert set(tables) == {"gravity", "kinematic"}
    for shift, t in tables.items():
        assert len(t["tasks"]) == 36 and t["algos"] == ["iql", "dara", "bosa", "srpo", "igdf", "otdf", "dmc"]
        for algo in t["algos"]:  # every cell was read: the column sums are the paper's printed totals
            assert sum(row[algo][0] for row in t["tasks"].values()) == pytest.approx(t["totals"][algo], abs=0.05)
    assert tables["gravity"]["tasks"]["hopper-gravity-m-m"]["otdf"] == [32.4, 8.0]
    assert tables["gravity"]["totals"]["dmc"] == 1632.7 and tables["kinematic"]["totals"]["dmc"] == 1902.2


def test_the_paper_tables_are_what_the_extractor_reads_from_the_paper():
    import importlib.util
    import json

    from conftest import SHARED

    tex = SHARED / "paper" / "DmC-paper.tex"
    if not tex.exists():
        pytest.skip(f"needs the paper at {tex} (../shared is absent)")
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("extract", root / "bench" / "extract_paper_tables.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    committed = json.loads((root / "src" / "dmc" / "experiments" / "paper_tables.json").read_text())["tables"]
    assert mod.extract(tex.read_text()) == committed


def test_paper_comparison_orders_and_counts_agreeing_pairs():
    from dmc.experiments.report import paper_comparison

    def row(algo, last, best):
        return {"profile": "cpu", "task": "hopper-gravity-m-m", "algo": algo, "last_mean": last, "best_mean": best}

    # paper: OTDF 32.4 > DmC 30.6 > IQL 11.2
    comp = paper_comparison([row("iql", 5.0, 20.0), row("otdf", 10.0, 15.0), row("dmc", 12.0, 40.0),
                             {**row("dmc", 1.0, 1.0), "task": "not-a-paper-task"}])
    assert len(comp) == 1 and comp[0]["paper_order"] == "OTDF > DmC > IQL"
    assert comp[0]["last"]["order"] == "DmC > OTDF > IQL" and comp[0]["last"]["pairs_agree"] == 2
    assert comp[0]["best"]["order"] == "DmC > IQL > OTDF" and comp[0]["best"]["pairs_agree"] == 1
    assert comp[0]["last"]["pairs"] == 3


def test_budgets_are_stated_and_disagreements_flagged(tmp_path):
    from dmc.experiments.report import budgets

    a = {"task": "hopper-gravity-m-m", "algo": "iql", "seed": 0, "profile": "cpu",
         "normalized_score": {"last": 1.0, "best": 2.0}, "budgets": {"iql_steps": 60000, "eval_every": 10000},
         "target_file": "/somewhere/T.hdf5", "source_file": "/cache/S.hdf5", "inputs": {"source": "ab" * 32}}
    b = {**a, "seed": 1, "budgets": {"iql_steps": 30000, "eval_every": 10000}, "source_file": "/other/S.hdf5"}
    got = budgets([a, b])["cpu"]
    assert got["fields"] == {"iql_steps": ["30000", "60000"], "eval_every": ["10000"]}
    # named by file name and content hash, so the same bytes under two cache paths are one entry
    assert got["data"] == ["source: S.hdf5 (sha256 abababababab)", "target: T.hdf5"]
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "a.json").write_text(json.dumps(a))
    (tmp_path / "in" / "b.json").write_text(json.dumps(b))
    (tmp_path / "intro.md").write_text("Commands: `dmc sweep ...`")
    written = write_report([tmp_path / "in"], tmp_path / "out", intro=tmp_path / "intro.md")
    md = Path(written["md"]).read_text()
    assert "iql_steps (differs: 30000 / 60000)" in md and "eval_every 10000" in md
    assert md.index("Commands: `dmc sweep ...`") < md.index("## Profile cpu")
    page = write_report([tmp_path / "in"], tmp_path / "out", intro=tmp_path / "intro.md",
                        markdown=tmp_path / "RESULTS.md")
    assert page["md"] == page["markdown"] == str(tmp_path / "RESULTS.md")  # the page, and no results.md beside it
    top = (tmp_path / "RESULTS.md").read_text()
    assert "](out/figures/" in top and "differs: 30000 / 60000 learner steps" in top
    assert top.index("Commands: `dmc sweep ...`") < top.index("## Per task: cpu-v2@native")
    with pytest.raises(DmcError, match="nope.md"):
        write_report([tmp_path / "in"], tmp_path / "out", intro=tmp_path / "nope.md")


def test_records_from_before_physics_existed_get_their_own_native_tables(tmp_path):
    """A record without ``physics`` was made in the installed MuJoCo's physics: its profile is shown as
    cpu@native, never averaged with the default (mujoco210) physics' cpu records."""
    from dmc.experiments.report import load_records, summarize

    old = {k: v for k, v in rec(HOP, "iql", 0, 10.0).items() if k != "physics"}
    jsonl(tmp_path / "r.jsonl", [old, rec(HOP, "iql", 0, 30.0)])
    runs, *_ = load_records([tmp_path / "r.jsonl"])
    rows = {(r["profile"], r["algo"]): r for r in summarize(runs)}
    assert rows["cpu@native", "iql"]["last_mean"] == 10.0 and rows["cpu", "iql"]["last_mean"] == 30.0


def test_final_evaluations_over_many_episodes_get_their_own_table(tmp_path):
    def fe(final, best):
        return {"final_evaluation": {"episodes": 100, "seed": 100_000,
                                     "final": {"step": 200, "normalized": final, "se": 2.0, "return_mean": 0.0,
                                               "length_mean": 500.0, "falls": 40},
                                     "best": {"step": 100, "normalized": best, "se": 4.0, "return_mean": 0.0,
                                              "length_mean": 300.0, "falls": 70}}}

    records = [rec(WALK, "dmc", 0, 30.0, best=50.0, **fe(32.0, 48.0)), rec(WALK, "dmc", 1, 20.0, best=40.0, **fe(28.0, 20.0)),
               rec(WALK, "iql", 0, 40.0, best=45.0)]  # an older record without one: not in that table
    written = write_report([jsonl(tmp_path / "r.jsonl", records)], tmp_path / "report")
    md = Path(written["md"]).read_text()
    rows = md_table(md, "## The final and best policies evaluated again over many episodes")
    assert rows[0][:5] == ["Profile", "Task", "Algo", "Seeds", "Episodes"] and len(rows) == 2
    assert rows[1] == ["cpu", WALK, "DmC", "0,1", "100", "25.0", "30.0 ± 2.0 [se 2.0, 500 steps]", "45.0",
                       "34.0 ± 14.0 [se 4.0, 300 steps]"]
    plain = write_report([jsonl(tmp_path / "p.jsonl", records[2:])], tmp_path / "plain")
    assert "evaluated again over many episodes" not in Path(plain["md"]).read_text()


def test_two_records_of_one_name_made_from_other_data_are_said_not_merged(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "r.json").write_text(json.dumps(rec("hopper-gravity-m-m", "dmc", 0, 10.0, inputs={"source": "aa" * 32,
                                                                                         "target": "cc" * 32})))
    (b / "r.json").write_text(json.dumps(rec("hopper-gravity-m-m", "dmc", 0, 30.0, inputs={"source": "bb" * 32,
                                                                                         "target": "cc" * 32})))
    runs, _, _, skipped = load_records([a, b])
    assert [r["normalized_score"]["last"] for r in runs] == [30.0]  # the later argument's
    assert len(skipped) == 1 and "other inputs" in skipped[0]["reason"] and "aaaaaaaa" in skipped[0]["reason"]
    assert skipped[0]["from"].endswith("a/r.json")
    # the same data read twice (a sweep and its published copy) is one run, said nowhere
    (b / "r.json").write_text(json.dumps(rec("hopper-gravity-m-m", "dmc", 0, 30.0, inputs={"source": "aa" * 32,
                                                                                         "target": "cc" * 32})))
    assert load_records([a, b])[3] == []
