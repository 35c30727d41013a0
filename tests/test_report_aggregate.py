"""rliable-style aggregates in dmc report: IQM, mean, probability of improvement and performance profiles with
stratified bootstrap CIs (dmc.experiments.aggregate), and their tables, CSV and figures (no training)."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from dmc.cli import main
from dmc.experiments import aggregate as A
from dmc.experiments.report import AGGREGATE_HEADING, aggregates, write_report

HOP, ANT, WALK, HOP_K = "hopper-gravity-m-m", "ant-gravity-mr-e", "walker2d-gravity-m-me", "hopper-kinematic-me-m"


def rec(task, algo, seed, last, best=None, profile="cpu"):
    return {"task": task, "algo": algo, "seed": seed, "profile": profile, "physics": "mujoco210",
            "normalized_score": {"last": float(last), "best": float(last if best is None else best)}}


def jsonl(path: Path, rows) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def records(scores: dict[tuple[str, str], list[float]], **kw) -> list[dict]:
    """{(task, algo): [score of seed 0, seed 1, ...]} -> run records (best = last)."""
    return [rec(t, a, s, x, **kw) for (t, a), xs in scores.items() for s, x in enumerate(xs)]


def aggregate_section(md: str) -> str:
    return md.split(f"## {AGGREGATE_HEADING}\n", 1)[1].split("\n## ", 1)[0]


def md_table(md: str, heading: str) -> list[list[str]]:
    block = re.split(r"\n#{2,4} ", md.split(heading + "\n", 1)[1], maxsplit=1)[0]
    rows = [line for line in block.splitlines() if line.startswith("|") and not line.startswith("|---")]
    return [[c.strip() for c in r.strip("|").split("|")] for r in rows]


# ---- the statistics ----------------------------------------------------------------------------------------


def test_iqm_is_the_mean_of_the_middle_half_and_not_the_mean():
    m = np.array([[7.0, 2.0], [1.0, 8.0], [5.0, 3.0], [4.0, 6.0]])  # 8 values 1..8 as (runs, tasks)
    assert A.iqm(m) == pytest.approx((3 + 4 + 5 + 6) / 4)
    assert A.iqm(m) == scipy.stats.trim_mean(m, 0.25, axis=None)  # rliable's aggregate_iqm, exactly
    assert A.mean(m) == pytest.approx(4.5)
    skewed = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0], [2.0, 100.0]])
    assert A.iqm(skewed) == pytest.approx(0.25) and A.mean(skewed) == pytest.approx(103 / 8)
    rng = np.random.default_rng(3)
    r = rng.normal(size=(5, 7))  # 35 values: trim_mean cuts int(8.75) = 8 from each end
    assert A.iqm(r) == pytest.approx(np.sort(r.ravel())[8:27].mean())
    assert A.mean(r) == np.mean(np.mean(r, axis=0))  # rliable's aggregate_mean
    assert A.iqm([r[:, j] for j in range(7)]) == A.iqm(r)  # per-task lists of equal length: the same


def test_unequal_seed_counts_weigh_every_task_the_same():
    ragged = [[0.0], [100.0, 100.0, 100.0]]
    assert A.iqm(ragged) == 50.0 and A.mean(ragged) == 50.0  # pooling the 4 runs would give IQM 100, mean 75
    rng = np.random.default_rng(0)
    tasks = [rng.normal(size=n) for n in (2, 3, 1, 6)]
    # the IQM is trim_mean of the rectangle where task t's runs are each repeated lcm / n_t times
    rect = np.stack([np.repeat(t, 6 // len(t)) for t in tasks], axis=1)
    assert A.iqm(tasks) == pytest.approx(scipy.stats.trim_mean(rect, 0.25, axis=None), abs=1e-12)
    assert A.mean(tasks) == pytest.approx(np.mean([t.mean() for t in tasks]))
    # the batched versions the bootstrap uses agree with the point estimates
    values, counts = A._flat(tasks)
    assert A._iqm_rows(values[None], counts)[0] == pytest.approx(A.iqm(tasks))
    assert A._mean_rows(values[None], counts)[0] == pytest.approx(A.mean(tasks))
    assert A.score_distribution(tasks, [0.0])[0] == pytest.approx(np.mean([(t > 0).mean() for t in tasks]))


def test_bootstrap_ci_contains_the_estimate_narrows_with_runs_and_is_seeded():
    rng = np.random.default_rng(1)
    few = rng.normal(50, 10, (4, 3))
    many = np.tile(few, (16, 1))  # the same spread, 16 times the runs: the interval shrinks about 4-fold
    est_few, est_many = A.interval_estimates(few, reps=1000), A.interval_estimates(many, reps=1000)
    for est in (est_few, est_many):
        for point, lo, hi in est.values():
            assert lo < point < hi
    for stat in ("iqm", "mean"):
        assert est_many[stat][2] - est_many[stat][1] < 0.5 * (est_few[stat][2] - est_few[stat][1])
    assert A.interval_estimates(few, reps=1000, seed=0) == A.interval_estimates(few, reps=1000, seed=0)
    assert A.interval_estimates(few, reps=1000, seed=1) != A.interval_estimates(few, reps=1000, seed=0)
    lo, hi = A.interval_estimates(few, reps=1000)["mean"][1:]  # the mean's bootstrap spread is its standard error
    se = np.sqrt((few.var(axis=0) / 4).sum()) / 3
    assert 2.5 * se < hi - lo < 5 * se


def test_ci_collapses_to_a_point_when_every_task_has_equal_runs():
    tasks = [[3.0, 3.0, 3.0], [10.0, 10.0], [7.0]]
    est = A.interval_estimates(tasks, reps=500)
    assert est["iqm"] == (A.iqm(tasks),) * 3 and est["mean"] == (pytest.approx(20 / 3),) * 3
    prof, lo, hi = A.performance_profile(tasks, [5.0], reps=500)
    assert prof[0] == lo[0] == hi[0] == pytest.approx(2 / 3)


@pytest.mark.parametrize("n", [1, 2, 5])
def test_stratified_resampling_never_mixes_tasks(n):
    scores = np.column_stack([np.zeros(n), np.full(n, 100.0)])  # task A all 0, task B all 100
    est = A.interval_estimates(scores, reps=500)
    assert est["mean"] == (50.0, 50.0, 50.0) and est["iqm"] == (50.0, 50.0, 50.0)
    tasks = [np.arange(3.0), 10 + np.arange(2.0), 20 + np.arange(4.0)]
    boot = A.stratified_resample(tasks, 200, np.random.default_rng(0))
    assert boot.shape == (200, 9)
    for block, task in zip(np.split(boot, [3, 5], axis=1), tasks):
        assert np.isin(block, task).all()
    assert len(np.unique(boot[:, :3])) == 3  # and it does resample within a task


def test_probability_of_improvement():
    rng = np.random.default_rng(2)
    y = rng.normal(0, 1, (5, 3))
    assert A.probability_of_improvement(y + 10, y) == 1.0
    assert A.probability_of_improvement(y, y) == 0.5
    assert A.probability_of_improvement(y - 10, y) == 0.0
    # hand count, x = [1, 2, 3] vs y = [2, 2, 4]: 1 beats none; 2 ties twice (2 × ½); 3 beats both 2s -> 3 / 9
    assert A.probability_of_improvement([[1, 2, 3]], [[2, 2, 4]]) == pytest.approx(1 / 3)
    u = scipy.stats.mannwhitneyu([1, 2, 3], [2, 2, 4], alternative="greater").statistic
    assert u / 9 == pytest.approx(1 / 3)
    # averaged over tasks, each with its own run counts: (1/3 + 1) / 2
    assert A.probability_of_improvement([[1, 2, 3], [5.0]], [[2, 2, 4], [1.0, 2.0]]) == pytest.approx(2 / 3)
    assert A.probability_of_improvement_ci(y + 10, y, reps=500) == (1.0, 1.0, 1.0)
    assert A.probability_of_improvement_ci(y - 10, y, reps=500) == (0.0, 0.0, 0.0)
    x = rng.normal(0.5, 1, (5, 3))
    p, lo, hi = A.probability_of_improvement_ci(x, y, reps=1000)
    assert lo < p < hi and 0 <= lo and hi <= 1
    assert (p, lo, hi) == A.probability_of_improvement_ci(x, y, reps=1000)


def test_performance_profile():
    scores = np.array([[10.0, 20.0], [30.0, 40.0]])
    prof, lo, hi = A.performance_profile(scores, [-1.0, 15.0, 35.0, 41.0], reps=500)
    assert prof.tolist() == [1.0, 0.75, 0.25, 0.0]
    assert lo[0] == hi[0] == 1.0 and lo[-1] == hi[-1] == 0.0  # below / above all scores: no uncertainty
    assert lo[1] <= 0.75 <= hi[1] and lo[1] < hi[1]
    taus = A.tau_grid([scores.ravel()])
    assert len(taus) == 101 and taus[0] == 0.0 and taus[-1] == 40.0
    assert np.all(np.diff(A.score_distribution(scores, taus)) <= 0)


# ---- which records are aggregated --------------------------------------------------------------------------


def test_completeness_rule_and_left_out_algorithms():
    runs = records({(HOP, "iql"): [10, 20], (HOP, "dmc"): [30, 40],
                    (ANT, "iql"): [50], (ANT, "dmc"): [60, 70, 80],
                    (WALK, "dmc"): [1000, 1000],  # iql has no walker run: walker stays out
                    (HOP_K, "dmc-k"): [5, 5]})  # shares no task with the others: left out
    aggs = {(g["profile"], g["scope"], g["variant"]): g for g in aggregates(runs, reps=200)}
    assert set(aggs) == {("cpu", s, v) for s in ("gravity", "kinematic", "overall") for v in ("last", "best")}
    g = aggs["cpu", "gravity", "last"]
    assert g["algos"] == ["iql", "dmc"] and g["tasks"] == [ANT, HOP] and g["left_out_tasks"] == [WALK]
    dmc = {r["algo"]: r for r in g["rows"]}["dmc"]
    assert dmc["mean"] == pytest.approx((35 + 70) / 2) and dmc["n_runs"] == 5 and dmc["n_tasks"] == 2
    assert {r["algo"]: r for r in g["rows"]}["iql"]["p_dmc_gt"][0] == 1.0 and dmc["p_dmc_gt"] is None
    overall = aggs["cpu", "overall", "last"]
    assert overall["algos"] == ["iql", "dmc"] and overall["dropped"] == ["dmc-k"] and len(overall["tasks"]) == 2
    kin = aggs["cpu", "kinematic", "last"]  # alone in its shift, dmc-k gets its own aggregate
    assert kin["algos"] == ["dmc-k"] and kin["dropped"] == [] and kin["rows"][0]["iqm"] == 5.0
    # a lone algorithm, or one without dmc, gets no P(DmC > ·) column and no bold
    assert all(r["p_dmc_gt"] is None for r in kin["rows"]) and kin["bold"] == {"iqm": None, "mean": None}
    other = aggregates(records({(HOP, "iql"): [1, 2], (HOP, "iql-target"): [30, 31]}), reps=200)
    assert [r["algo"] for r in other[0]["rows"]] == ["iql", "iql-target"]
    assert all(r["p_dmc_gt"] is None for r in other[0]["rows"])



def test_aggregate_algos_and_pairwise_comparisons_on_the_tasks_both_have():
    runs = records({(HOP, "iql"): [10, 20], (HOP, "dmc"): [30, 15], (HOP, "bosa"): [40],
                    (ANT, "iql"): [50, 60], (ANT, "dmc"): [55, 65], (ANT, "dmc-robust"): [70, 80]})
    g = next(g for g in aggregates(runs, reps=200, algos=("dmc", "dmc-robust", "iql"))
             if g["scope"] == "gravity" and g["variant"] == "last")
    # bosa stays out of the aggregate; dmc-robust (ANT only) limits it to ANT
    assert g["algos"] == ["iql", "dmc", "dmc-robust"] and g["not_aggregated"] == ["bosa"] and g["tasks"] == [ANT]
    pair = {r["algo"]: r for r in g["pairwise"]}
    # P(dmc > iql) on both tasks (in the order of their names): 3/4 on each
    assert pair["iql"]["p_dmc_gt"][0] == pytest.approx(0.75) and pair["iql"]["p_dmc_gt_tasks"] == 2
    assert pair["iql"]["p_dmc_gt"] == A.probability_of_improvement_ci(
        [np.array([55.0, 65.0]), np.array([30.0, 15.0])], [np.array([50.0, 60.0]), np.array([10.0, 20.0])], reps=200)
    assert pair["bosa"]["p_dmc_gt"][0] == 0.0 and pair["bosa"]["p_dmc_gt_tasks"] == 1  # HOP: 30, 15 < 40
    assert pair["bosa"]["p_robust_gt"] is None and pair["bosa"]["p_robust_gt_tasks"] == 0  # no common task
    assert pair["iql"]["p_robust_gt"][0] == 1.0 and pair["iql"]["p_robust_gt_tasks"] == 1
    assert pair["dmc"]["p_dmc_gt"] is None and pair["dmc"]["p_robust_gt"][0] == 1.0
    # within the aggregate, P(dmc > iql) is on its one task only
    assert {r["algo"]: r for r in g["rows"]}["iql"]["p_dmc_gt"][0] == pytest.approx(0.75)
    assert "bosa" not in {r["algo"] for r in g["rows"]}
    # every algorithm, as before, where algos is not given: bosa enters and the aggregate shrinks to HOP's pair
    every = next(g for g in aggregates(runs, reps=200) if g["scope"] == "gravity" and g["variant"] == "last")
    assert every["not_aggregated"] == [] and "bosa" in every["algos"] and every["tasks"] == [HOP]


def test_report_page_shows_pairwise_table_and_checks_aggregate_names(tmp_path, capsys):
    runs = records({(HOP, "iql"): [10, 20], (HOP, "dmc"): [30, 15], (HOP, "bosa"): [40],
                    (ANT, "iql"): [50, 60], (ANT, "dmc"): [55, 65]})
    src = jsonl(tmp_path / "recs" / "results.jsonl", runs)
    page = tmp_path / "RESULTS.md"
    assert main(["report", str(src), "--out", str(tmp_path / "rep"), "--markdown", str(page),
                 "--aggregate", "dmc,iql", "--quiet"]) == 0
    md = page.read_text()
    agg_rows = md_table(md, "### Aggregate: profile cpu, gravity shift, last evaluation")
    assert [r[0] for r in agg_rows[1:]] == ["DmC", "IQL"] and "Not aggregated" in md
    pair = md_table(md, "#### Pairwise, on the tasks both have: profile cpu, gravity shift, last evaluation")
    assert pair[0] == ["Algorithm X", "P(DmC > X) [95% CI] (tasks)"]
    assert {r[0]: r[1] for r in pair[1:]}["BOSA"].endswith("(1)")
    assert {r[0]: r[1] for r in pair[1:]}["IQL"].startswith("0.75 ") and "Pairwise, on the tasks" in \
        (tmp_path / "rep" / "index.html").read_text()
    with open(tmp_path / "rep" / "pairwise.csv") as f:
        by = {(r["scope"], r["variant"], r["algo"]): r for r in csv.DictReader(f)}
    iql = by["gravity", "last", "iql"]
    assert float(iql["p_dmc_gt"]) == 0.75 and iql["p_dmc_gt_tasks"] == "2"
    assert by["gravity", "last", "bosa"]["p_dmc_gt_tasks"] == "1" and ("gravity", "last", "dmc") not in by
    before = page.read_text()
    capsys.readouterr()
    assert main(["report", str(src), "--out", str(tmp_path / "rep"), "--markdown", str(page),
                 "--aggregate", "dmc,dmcc"]) == 2
    assert "--aggregate: unknown algorithm 'dmcc'" in capsys.readouterr().err
    assert page.read_text() == before  # nothing written over


# ---- what dmc report writes --------------------------------------------------------------------------------


def test_bold_only_where_the_cis_do_not_overlap(tmp_path):
    apart = records({(HOP, "iql"): [10, 11, 12], (HOP, "dmc"): [90, 91, 92],
                     (ANT, "iql"): [10, 12, 14], (ANT, "dmc"): [80, 85, 90]})
    close = records({(HOP, "iql"): [10, 50, 90], (HOP, "dmc"): [20, 60, 80],
                     (ANT, "iql"): [30, 40, 50], (ANT, "dmc"): [35, 45, 40]})
    heading = "### Aggregate: profile cpu, gravity shift, last evaluation"
    w = write_report([jsonl(tmp_path / "apart.jsonl", apart)], tmp_path / "apart", reps=500)
    md = Path(w["md"]).read_text()
    assert "is bold only where its interval does not overlap the interval of the next-best one" in md
    rows = md_table(md, heading)
    assert rows[0] == ["Algorithm", "Runs", "IQM [95% CI]", "Mean [95% CI]", "P(DmC > algorithm) [95% CI]"]
    assert rows[1][:2] == ["IQL", "6"] and not rows[1][2].startswith("**") and rows[1][4] == "1.00 [1.00, 1.00]"
    assert rows[2][0] == "DmC" and rows[2][2].startswith("**") and rows[2][3].startswith("**") and rows[2][4] == "–"
    assert "<b>" in Path(w["html"]).read_text().split(AGGREGATE_HEADING, 1)[1]
    w = write_report([jsonl(tmp_path / "close.jsonl", close)], tmp_path / "close", reps=500)
    md = Path(w["md"]).read_text()
    rows = md_table(md, heading)
    lo_hi = [tuple(float(x) for x in c.split("[")[1].rstrip("]").split(", ")) for c in (rows[1][2], rows[2][2])]
    assert lo_hi[0][1] >= lo_hi[1][0]  # the intervals overlap ...
    assert "**" not in aggregate_section(md)  # ... so nothing is bold
    assert "<b>" not in Path(w["html"]).read_text().split(AGGREGATE_HEADING, 1)[1].split("<h2>", 1)[0]
    single = records({(HOP, "iql"): [10], (HOP, "dmc"): [90], (ANT, "iql"): [10, 11], (ANT, "dmc"): [90, 91]})
    w = write_report([jsonl(tmp_path / "single.jsonl", single)], tmp_path / "single", reps=500)
    rows = md_table(Path(w["md"]).read_text(), heading)
    lo_hi = [tuple(float(x) for x in c.split("[")[1].rstrip("]").split(", ")) for c in (rows[1][2], rows[2][2])]
    assert rows[2][0] == "DmC" and lo_hi[0][1] < lo_hi[1][0]  # the intervals are apart ...
    assert "**" not in aggregate_section(Path(w["md"]).read_text())  # ... but one seed on Hopper: no bold


def test_cli_report_writes_aggregate_csv_and_profile_figures(tmp_path, capsys):
    scores = {(HOP, "iql"): [10, 20], (HOP, "dmc"): [30, 40, 50], (ANT, "iql"): [5], (ANT, "dmc"): [25, 35],
              (HOP_K, "iql"): [1, 2], (HOP_K, "dmc"): [3, 4]}
    jsonl(tmp_path / "sweep" / "results.jsonl", records(scores) + records({(HOP, "dmc"): [70]}, profile="demo"))
    out = tmp_path / "rep"
    assert main(["report", str(tmp_path / "sweep"), "--out", str(out), "--json"]) == 0
    written = json.loads(capsys.readouterr().out)
    assert written["aggregate_csv"] == str(out / "aggregate.csv")
    with open(out / "aggregate.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[:12] == ["profile", "scope", "variant", "algo", "n_tasks", "n_runs", "iqm", "iqm_lo",
                                  "iqm_hi", "mean", "mean_lo", "mean_hi"]
    keys = [(r["profile"], r["scope"], r["variant"], r["algo"]) for r in rows]
    assert keys == [("cpu", s, v, a) for s in ("gravity", "kinematic", "overall") for v in ("last", "best")
                    for a in ("iql", "dmc")] + \
        [("demo", s, v, "dmc") for s in ("gravity", "overall") for v in ("last", "best")]
    by = {k: r for k, r in zip(keys, rows)}
    r = by["cpu", "overall", "last", "dmc"]
    assert (r["n_tasks"], r["n_runs"]) == ("3", "7")
    assert float(r["mean"]) == pytest.approx((40 + 30 + 3.5) / 3)
    assert float(r["iqm_lo"]) <= float(r["iqm"]) <= float(r["iqm_hi"])
    r = by["cpu", "gravity", "best", "iql"]
    assert float(r["mean"]) == pytest.approx((15 + 5) / 2) and float(r["p_dmc_gt"]) == 1.0
    assert by["cpu", "gravity", "best", "dmc"]["p_dmc_gt"] == ""
    assert float(by["demo", "gravity", "last", "dmc"]["iqm"]) == 70.0  # profiles are never pooled
    for name in ("cpu-gravity-last-profile.png", "cpu-overall-best-profile.png", "demo-gravity-last-profile.png"):
        png = out / "figures" / name
        assert str(png) in written["figures"] and png.read_bytes()[:4] == b"\x89PNG" and png.stat().st_size > 1000
        assert f'src="figures/{name}"' in (out / "index.html").read_text()
    md = (out / "results.md").read_text()
    assert f"## {AGGREGATE_HEADING}" in md and "(figures/cpu-overall-last-profile.png)" in md
    demo = md_table(md, "### Aggregate: profile demo, gravity shift, last evaluation")
    assert demo[0] == ["Algorithm", "Runs", "IQM [95% CI]", "Mean [95% CI]"]  # dmc alone: no P(DmC > ·)
