"""The results page (``dmc report --markdown``), the archive of older profiles (``--archive``) and profile
names that say what differs from the base profile."""

from __future__ import annotations

import json

from dmc.experiments.profiles import get_run_profile
from dmc.experiments.report import _headline, _run_minutes, load_records, write_report

HOP, HOP_K = "hopper-gravity-m-m", "hopper-kinematic-m-m"


def rec(algo, seed, final, profile="cpu", task=HOP, **extra):
    return {"task": task, "algo": algo, "seed": seed, "profile": profile, "physics": "mujoco210",
            "normalized_score": {"last": final - 1, "best": final + 5},
            "budgets": {"iql_steps": 60000, "eval_every": 5000, "eval_episodes": 10, "final_eval_episodes": 100,
                        "defaults": "2026-12-22"},
            "curve": [{"step": s, "normalized": final * s / 6, "return_mean": 0.0} for s in range(1, 7)],
            "final_evaluation": {"episodes": 100, "seed": 100000,
                                 "final": {"normalized": final, "se": 0.5, "length_mean": 300.0},
                                 "best": {"normalized": final + 2, "se": 0.5, "length_mean": 300.0}}, **extra}


def test_a_hashed_profile_name_is_spelled_out_from_the_record_budgets(tmp_path):
    name = get_run_profile("cpu", learner_overrides={"beta": 0.0}).name  # cpu+<6 hex digits>
    r = rec("iql-target", 0, 10.0, profile=name)
    r["budgets"]["learner_overrides"] = {"beta": 0.0}
    old = {**rec("iql", 0, 5.0, profile=get_run_profile("cpu", prior_lambda=1.0).name), "physics": None}
    old["budgets"] = {"prior_lambda": 1.0}  # before the defaults of 2026-12-22, before physics existed
    (tmp_path / "a.json").write_text(json.dumps(r))
    (tmp_path / "b.json").write_text(json.dumps({k: v for k, v in old.items() if k != "physics"}))
    profiles = sorted(x["profile"] for x in load_records(tmp_path)[0])
    assert profiles == ["cpu+learner.beta=0", "cpu-v2+prior_lambda=1@native"]


def test_the_page_shows_the_current_profiles_and_the_archive_the_others(tmp_path):
    records = tmp_path / "results"
    records.mkdir()
    rows = [rec("dmc", 0, 40.0), rec("dmc", 1, 50.0), rec("iql", 0, 10.0), rec("iql", 1, 14.0),
            rec("iql-target", 0, 20.0, task=HOP_K), {**rec("dmc", 0, 99.0), "profile": "cpu-v1"}]
    for i, r in enumerate(rows):
        (records / f"{i}.json").write_text(json.dumps(r))
    findings = tmp_path / "docs" / "findings.md"
    findings.parent.mkdir()
    findings.write_text("# Findings\n\n## Does DmC beat IQL?\n\nOn hopper, yes. More\nhere.\n\n## Why?\n\nBecause.\n")
    out, page, archive = tmp_path / "results" / "report", tmp_path / "RESULTS.md", tmp_path / "docs" / "archive.md"
    written = write_report([records], out, markdown=page, archive=archive, findings=findings, reps=100)
    assert written["md"] == str(page) and not (out / "results.md").exists()
    md = page.read_text()
    headings = [ln for ln in md.splitlines() if ln.startswith("## ")]
    assert headings == ["## Per task: cpu, final policy over 100 episodes", "## Aggregates", "## Learning curves",
                        "## Findings"]
    assert md.startswith("# dmc report: results\n\n5 runs: 2 tasks") and "60k learner steps" in md
    table = md.split("### cpu: gravity shift\n\n", 1)[1].split("\n\n", 1)[0].splitlines()
    assert table[0] == "| Task | DmC | IQL | paper DmC | paper IQL |"
    assert table[2] == f"| {HOP} | **45.0 ± 5.0 (2)** | 12.0 ± 2.0 (2) | 30.6 ± 5.5 | 11.2 ± 1.1 |"
    assert f"| {HOP_K} | **20.0 ± 0.5† (1)** |" in md  # one seed: the error over its episodes, marked
    assert "- DmC above IQL on 1 of 1 task (gravity 1 of 1); the paper: gravity 36 of 36, kinematic 35 of 36." in md
    assert "99.0" not in md  # cpu-v1 is in the archive only
    assert "P(DmC > algorithm)" in md and "(results/report/figures/cpu-hopper-gravity-m-m-curves.png)" in md
    assert "- [Does DmC beat IQL?](docs/findings.md#does-dmc-beat-iql) On hopper, yes." in md
    assert "[archive.md](docs/archive.md)" in md
    old = archive.read_text()
    assert old.startswith("# dmc report: archive") and "## Profile cpu-v1" in old and "## Profile cpu\n" not in old


def test_a_resumed_run_counts_every_process_that_trained_it_under_either_field_name():
    stages = {"stage_seconds": {"diffusion": 60.0, "train": 60.0}}
    assert _run_minutes(stages) == 2.0
    assert _run_minutes({**stages, "resumed": {"train_seconds_total": 240.0}}) == 5.0
    old = {**stages, "resumed": {"train_seconds_all_sessions": 240.0}}  # the field's name before 2026-12-22
    assert _run_minutes(old) == 5.0


def test_a_diffusion_run_under_another_denoiser_budget_is_named_by_it():
    """The cpu denoiser's budget changed on 2026-12-22 (10k -> 30k steps): a DmC record made before
    must not average into today's cpu rows; an IQL record, which trains no denoiser, stays cpu."""
    from dmc.experiments.profiles import PROFILES
    from dmc.experiments.report import _defaults_label

    now = dict(PROFILES["cpu"].diffusion_overrides)
    before = {**now, "train_steps": 10_000}
    rec = lambda algo, diff: {"algo": algo, "profile": "cpu", "budgets": {"defaults": "2026-12-22",
                                                                          "diffusion_overrides": diff}}
    assert now["train_steps"] != 10_000
    assert _defaults_label(rec("dmc", before))["profile"] == "cpu+diffusion.train_steps=10000"
    assert _defaults_label(rec("dmc-robust", before))["profile"] == "cpu+diffusion.train_steps=10000"
    assert _defaults_label(rec("dmc", now))["profile"] == "cpu"
    assert _defaults_label(rec("iql", before))["profile"] == "cpu"
    old = {"algo": "dmc", "profile": "cpu", "budgets": {"diffusion_overrides": before}}  # older defaults
    assert _defaults_label(old)["profile"] == "cpu-v2"


def test_the_headline_claims_count_wins_per_shift_total_against_otdf_and_table_3s_order():
    G, K = "walker2d-gravity-m-m", HOP_K
    runs = [rec("dmc", 0, 40.0), rec("iql", 0, 10.0), rec("otdf", 0, 30.0),  # hopper-gravity: DmC wins
            rec("dmc", 0, 5.0, task=G), rec("iql", 0, 20.0, task=G), rec("otdf", 0, 10.0, task=G),
            rec("dmc-robust", 0, 25.0, task=K), rec("iql", 0, 20.0, task=K)]
    lines = _headline(runs, "final")
    assert "- DmC above IQL on 1 of 2 tasks (gravity 1 of 2); the paper: gravity 36 of 36, kinematic 35 of 36." in lines
    assert ("- Total score, gravity shift, over the 2 tasks both have: DmC 45.0, OTDF 40.0, +12.5% against OTDF; "
            "the paper: DmC 1632.7, 40.7% above OTDF (36 tasks).") in lines
    assert "- dmc-robust above IQL on 1 of 1 task (kinematic 1 of 1)." in lines
    assert "- Table 3's order (DARA, IGDF, OTDF, DmC-K): not run here on a common task." in lines
    four = [rec(a, 0, v) for a, v in (("dara", 1.0), ("igdf", 2.0), ("dmc-k", 4.0))]
    assert any(x.startswith("- Table 3's four, total over the 1 task all have: OTDF > dmc-k > IGDF > DARA (DARA 1.0, IGDF 2.0, OTDF 30.0, dmc-k 4.0)")
               for x in _headline(runs + four, "final"))
    assert _headline([rec("iql", 0, 1.0)], "final") == []


def test_the_diagnostics_table_shows_each_dmc_cell_beside_iql_with_its_last_row():
    from dmc.experiments.report import _diagnostics_table

    diag = {"source_normalized": 50.0, "actor_std": 0.1, "omega_mean": 0.4, "omega_kept": 0.5,
            "synthetic_share_kept": 0.9}
    a, b = rec("dmc", 0, 10.0), rec("dmc", 1, 20.0)
    for r, scale in ((a, 1.0), (b, 3.0)):
        r["curve"][-1].update({k: v * scale for k, v in diag.items()})
    old = rec("dmc-robust", 0, 5.0)  # a record from before the diagnostics: its score only
    lines = _diagnostics_table([a, b, old, rec("iql", 0, 12.0)], "final")
    assert lines[0] == "### DmC's diagnostics at the last evaluation"
    assert f"| {HOP} | DmC | 15.0 ± 5.0 (2) | 12.0 ± 0.5† (1) | 100.00 | 0.20 | 0.80 | 1.00 | 1.80 |" in lines
    assert f"| {HOP} | dmc-robust | 5.0 ± 0.5† (1) | 12.0 ± 0.5† (1) | – | – | – | – | – |" in lines
    assert _diagnostics_table([rec("iql", 0, 1.0)], "final") == []
