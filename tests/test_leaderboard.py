"""Leaderboards from records alone: grouping, ranking, files, determinism, figures, terminal tables."""

from __future__ import annotations

import copy
import csv
import io
import json
import random

import numpy as np
import pytest
from rich.console import Console
from scipy.stats import fisher_exact

from hirlbench.report.leaderboard import (
    build_leaderboard,
    group_sessions,
    leaderboard_rows,
    load_records,
    print_tables,
    score_groups,
    select_series,
)
from hirlbench.run.records import RecordStore
from hirlbench_metrics.realism import realism_report

SHA = "5" * 64
DATASET = {"name": "hirl-synth-v1", "path": "plugins/hirlbench_datasets/hirl-synth-v1/sessions.parquet", "sha256": SHA}
PROVENANCE = {"schema_version": 1, "hirlbench_version": "0.1.0", "git_commit": None, "packages": {}}
FAST = {"n_resamples": 200, "realism_resamples": 20}


# --------------------------------------------------------------------------- record builder


def _fake_events(metrics: dict, fb_rate: float) -> list[list[float]]:
    """Inline intervention ``events`` (rows of :data:`hirlbench.data.events.EVENT_FEATURES`, as
    the conditional realism reads them) for a fake session: one row per demonstration and
    feedback, their features shifted by the teacher's feedback rate so unlike teachers differ.
    Drawn from their own stream (seeded by the session's metrics), so the other fake values stay."""
    import zlib

    from hirlbench.data.events import EVENT_FEATURES

    rng = np.random.default_rng(zlib.crc32(repr(sorted(metrics.items())).encode()))
    n = max(metrics["demonstrations"] + metrics["feedback"], 1)
    rows = rng.normal(fb_rate / 40.0, 1.0, size=(n, len(EVENT_FEATURES)))
    rows[:, 0] = np.where(np.arange(n) < metrics["demonstrations"], 1.0, 2.0)
    return np.round(rows, 4).tolist()


def _fake_session(rng, demo_rate: float, fb_rate: float, p_done: float) -> dict:
    """``metrics``, ``trace`` and inline ``events`` of one session, shaped as docs/records.md describes them."""
    n_demo, n_fb = int(rng.poisson(demo_rate)), int(rng.poisson(fb_rate))
    done = bool(rng.random() < p_done)
    attempts = int(rng.integers(2, 9)) if done else None
    ttc = round(float(attempts * rng.uniform(25, 45)), 1) if done else None
    steps = int(ttc) if done else 600

    def progress(n):
        return np.round(np.sort(rng.beta(1.2, 2.0, n)), 4).tolist()

    return {
        "metrics": {
            "outcome": "Done" if done else "Time", "success": done, "attempts": attempts,
            "time_to_completion": ttc, "episodes": attempts or 12, "steps": steps, "session_time": float(steps),
            "total_reward": -float(steps) - 3.0, "demo_steps": 4 * n_demo, "demonstrations": n_demo,
            "feedback": n_fb, "feedback_positive": n_fb // 2,
            "ignored_over_budget": {"demonstration": 0, "feedback": 0},
            "greedy_success": float(rng.integers(0, 4)) / 3,
            "greedy_path_ratio": round(float(rng.uniform(1.0, 1.6)), 3) if done else None,
        },
        "trace": {"demo_progress": progress(n_demo), "feedback_progress": progress(n_fb),
                  "demonstrations": n_demo, "feedback": n_fb},
    } | {"events": None}


def session_records(teacher, task, n=10, *, version=1, family="learned", decision="argmax", backend="kinematic",
                    task_version=1, demo_rate=3.0, fb_rate=8.0, p_done=0.6, sha=SHA, seed=0):
    """``n`` session records of one teacher on one task."""
    rng = np.random.default_rng([seed, version, len(backend), *map(ord, teacher + task)])
    out = []
    for i in range(n):
        out.append({
            **PROVENANCE, "kind": "session",
            "key": f"session|{teacher}@{version}|{task}@{task_version}|{backend}|{decision}|{i:04d}",
            "run": {"seed": 0, "dataset": {**DATASET, "sha256": sha}},
            "teacher": {"name": teacher, "version": version, "family": family, "plugin": "test",
                        "params": {}, "decision": decision},
            "task": {"name": task, "version": task_version, "geometry": {}},
            "backend": backend, "session_config": {"demo_budget": 150, "feedback_budget": 75},
            "seeds": {"root": 0, "session_index": i, "spawn_key": [7, i]}, "wall_time_s": 0.5,
            **_fake_session(rng, demo_rate, fb_rate, p_done),
            "fold": {"index": i % 5, "folds": 5},
        })
        out[-1]["events"] = _fake_events(out[-1]["metrics"], fb_rate)
    return out


def human_record(task, n=8, *, demo_rate=4.0, fb_rate=12.0, p_done=0.8, sha=SHA, sessions=None):
    """The ``human`` record of ``task``: held-out sessions (metrics without the greedy evaluation)."""
    if sessions is None:
        rng = np.random.default_rng([99, *map(ord, task)])
        sessions = []
        for i in range(n):
            s = _fake_session(rng, demo_rate, fb_rate, p_done)
            for k in ("episodes", "session_time", "feedback_positive", "ignored_over_budget",
                      "greedy_success", "greedy_path_ratio"):
                del s["metrics"][k]
            s["events"] = _fake_events(s["metrics"], fb_rate)
            sessions.append({"session_id": f"{task}-h{i}", "participant_id": f"p{i:02d}", "task": task, "fold": i % 5, **s})
    return {**PROVENANCE, "kind": "human", "key": f"human|{sha}|{task}",
            "run": {"seed": 0, "dataset": {**DATASET, "sha256": sha}}, "task": {"name": task, "version": 1},
            "dataset": {**DATASET, "sha256": sha}, "participants": sorted({s["participant_id"] for s in sessions}),
            "sessions": sessions}


def predictive_record(teacher, macro_f1, *, version=1, protocol="grouped"):
    return {**PROVENANCE, "kind": "predictive", "key": f"predictive|{teacher}@{version}|{protocol}",
            "run": {"seed": 0, "dataset": DATASET}, "teacher": teacher, "teacher_version": version,
            "params": {}, "protocol": protocol, "seed": 0, "n_train": 100, "n_test": 20,
            "macro_f1": macro_f1, "balanced_accuracy": macro_f1 + 0.1}


TASKS = ("reach", "reach_obstacle")


def standard_records() -> list[dict]:
    """Two tasks; two learned teachers (one close to the humans), two scripted ones."""
    records = []
    for task in TASKS:
        records += session_records("human_like", task, demo_rate=4.0, fb_rate=12.0, p_done=0.8)
        records += session_records("layered_rf", task, demo_rate=1.5, fb_rate=3.0, p_done=0.5)
        records += session_records("oracle", task, family="scripted", decision="scripted",
                                   demo_rate=20.0, fb_rate=50.0, p_done=1.0)
        records += session_records("none", task, family="scripted", decision="scripted",
                                   demo_rate=0.0, fb_rate=0.0, p_done=0.1)
        records.append(human_record(task))
    records += [predictive_record("layered_rf", 0.61), predictive_record("layered_rf", 0.9, protocol="paper"),
                predictive_record("human_like", 0.55)]
    return records


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = tmp_path_factory.mktemp("lb")
    records = standard_records()
    return records, out, build_leaderboard(records, out, seed=0, **FAST)


def _teacher_rows(rows, task=None):
    return [r for r in rows if r["family"] != "human" and (task is None or r["task"] == task)]


# --------------------------------------------------------------------------- files


def test_every_file_is_written(built):
    _, out, paths = built
    for kind, name in (("md", "leaderboard.md"), ("csv", "leaderboard.csv"), ("json", "leaderboard.json"),
                       ("html", "leaderboard.html"), ("fig4", "fig4.png"), ("fig5", "fig5.png")):
        assert paths[kind] == out / name and paths[kind].stat().st_size > 0, name
    for fig in ("fig4", "fig5"):
        assert paths[fig].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob("*.tmp"))


def test_json_rows_carry_numbers_and_intervals(built):
    _, _, paths = built
    rows = json.loads(paths["json"].read_text(encoding="utf-8"))
    assert rows == paths["rows"]
    for row in _teacher_rows(rows):
        for key in ("teacher", "task", "realism", "success_rate", "realism_ci_low", "realism_ci_high",
                    "success_rate_ci_low", "success_rate_ci_high", "time_to_completion_ci_low",
                    "interventions_ci_high", "p_success", "bootstrap_seed", "bootstrap_resamples"):
            assert key in row, key
        assert isinstance(row["realism"], float) and isinstance(row["success_rate"], float)
        assert row["realism_ci_low"] <= row["realism_ci_high"]
        assert row["success_rate_ci_low"] <= row["success_rate"] <= row["success_rate_ci_high"]


def test_csv_has_the_json_columns_and_one_line_per_row(built):
    _, _, paths = built
    table = list(csv.DictReader(io.StringIO(paths["csv"].read_text(encoding="utf-8"))))
    assert len(table) == len(paths["rows"])
    assert list(table[0]) == list(paths["rows"][0])
    assert table[0]["teacher"] == paths["rows"][0]["teacher"]


def test_markdown_has_one_table_per_task_with_intervals(built):
    _, _, paths = built
    md = paths["md"].read_text(encoding="utf-8")
    assert md.count("\n## ") == len(TASKS)
    assert "## reach v1 · kinematic · hirl-synth-v1" in md
    assert "**human** (ceiling)" in md
    row = next(line for line in md.splitlines() if "`human_like` v1" in line)
    assert row.count("[") >= 5 and row.count("|") == 26  # 25 columns, valence NLL the last added


def test_html_is_self_contained_and_sortable(built):
    _, _, paths = built
    page = paths["html"].read_text(encoding="utf-8")
    assert "http" not in page
    assert "<link" not in page and "src=" not in page
    assert "<script>" in page and "<style>" in page and 'addEventListener("click"' in page
    assert page.count('<table class="lb">') == len(TASKS)


# --------------------------------------------------------------------------- rows


def test_rows_are_ranked_by_realism_within_each_task_with_the_human_reference_last(built):
    _, _, paths = built
    rows = paths["rows"]
    for task in TASKS:
        section = [r for r in rows if r["task"] == task]
        teachers = section[:-1]
        assert section[-1]["family"] == "human" and section[-1]["rank"] is None
        assert 0 < section[-1]["realism"] <= 1 and section[-1]["reference"].startswith("ceiling")
        assert [r["rank"] for r in teachers] == list(range(1, len(teachers) + 1))
        realism = [r["realism"] for r in teachers]
        assert realism == sorted(realism, reverse=True)
        assert teachers[0]["teacher"] == "human_like"  # drawn like the humans


def test_realism_is_the_plugins_report_on_the_rows_sessions(built):
    records, _, paths = built
    row = next(r for r in paths["rows"] if r["teacher"] == "layered_rf" and r["task"] == "reach")
    sims = [r for r in records if r.get("kind") == "session" and r["key"].startswith("session|layered_rf@1|reach@")]
    human = next(r for r in records if r["key"] == f"human|{SHA}|reach")["sessions"]
    from hirlbench_metrics.c2st import realism_score

    assert row["realism"] == pytest.approx(realism_score(sims, human), rel=1e-5)  # the headline: the C2ST
    assert row["realism_marginal"] == pytest.approx(realism_report(sims, human)["realism_score"], rel=1e-5)
    assert row["n_sessions"] == 10 and row["n_human"] == 8


def test_a_teacher_identical_to_the_humans_has_realism_one():
    human = human_record("reach")
    sims = session_records("clone", "reach", n=len(human["sessions"]))
    for sim, h in zip(sims, human["sessions"]):
        sim["metrics"], sim["trace"] = copy.deepcopy(h["metrics"]), copy.deepcopy(h["trace"])
        sim["events"], sim["fold"] = copy.deepcopy(h["events"]), {"index": h["fold"], "folds": 5}
    rows = leaderboard_rows([*sims, human], **FAST)
    assert rows[0]["teacher"] == "clone" and rows[0]["realism"] == 1.0
    # the classifier cannot tell a perfect copy's events from the people's in any resample
    assert rows[0]["realism_ci_low"] == 1.0 == rows[0]["realism_ci_high"]
    # the marginal score sees the same copy: 1, with resampling noise below it
    assert rows[0]["realism_marginal"] == 1.0


def test_realism_intervals_bracket_their_estimates(built):
    _, _, paths = built
    for row in _teacher_rows(paths["rows"]):
        assert 0.0 <= row["realism_ci_low"] <= row["realism"] <= row["realism_ci_high"] <= 1.0, row["teacher"]


def test_tests_against_humans_use_the_right_counts(built):
    records, _, paths = built
    row = next(r for r in paths["rows"] if r["teacher"] == "layered_rf" and r["task"] == "reach")
    sims = [r for r in records if r.get("kind") == "session" and r["key"].startswith("session|layered_rf@1|reach@")]
    human = next(r for r in records if r["key"] == f"human|{SHA}|reach")["sessions"]
    sim_done = sum(s["metrics"]["outcome"] == "Done" for s in sims)
    human_done = sum(s["metrics"]["outcome"] == "Done" for s in human)
    p = fisher_exact([[sim_done, len(sims) - sim_done], [human_done, len(human) - human_done]]).pvalue
    assert row["p_success"] == pytest.approx(p, rel=1e-5)
    assert 0.0 <= row["p_interventions"] <= 1.0 and 0.0 <= row["p_time_to_completion"] <= 1.0


def test_macro_f1_comes_from_the_grouped_protocol_and_only_for_learned_teachers(built):
    _, _, paths = built
    by_teacher = {r["teacher"]: r for r in _teacher_rows(paths["rows"], "reach")}
    assert by_teacher["layered_rf"]["macro_f1"] == 0.61  # not the 'paper' protocol's 0.9
    assert by_teacher["human_like"]["macro_f1"] == 0.55
    assert by_teacher["oracle"]["macro_f1"] is None and by_teacher["none"]["macro_f1"] is None


def test_completion_time_and_attempts_average_done_sessions_only(built):
    records, _, paths = built
    row = next(r for r in paths["rows"] if r["teacher"] == "layered_rf" and r["task"] == "reach")
    metrics = [r["metrics"] for r in records
               if r.get("kind") == "session" and r["key"].startswith("session|layered_rf@1|reach@")]
    done = [m for m in metrics if m["outcome"] == "Done"]
    assert 0 < len(done) < len(metrics)
    assert row["time_to_completion"] == pytest.approx(np.mean([m["time_to_completion"] for m in done]), rel=1e-5)
    assert row["attempts"] == pytest.approx(np.mean([m["attempts"] for m in done]), rel=1e-5)
    assert row["success_rate"] == pytest.approx(len(done) / len(metrics))


def test_two_teacher_versions_are_never_merged():
    records = [*session_records("layered_rf", "reach", n=6, version=1),
               *session_records("layered_rf", "reach", n=4, version=2, demo_rate=9.0), human_record("reach")]
    rows = _teacher_rows(leaderboard_rows(records, **FAST))
    assert sorted((r["teacher_version"], r["n_sessions"]) for r in rows) == [(1, 6), (2, 4)]


def test_two_backends_are_never_merged_or_ranked_together():
    records = [*session_records("oracle", "reach", n=5, backend="kinematic", family="scripted", decision="scripted"),
               *session_records("oracle", "reach", n=3, backend="pybullet", family="scripted", decision="scripted"),
               human_record("reach")]
    rows = leaderboard_rows(records, **FAST)
    teachers = _teacher_rows(rows)
    assert sorted((r["backend"], r["n_sessions"], r["rank"]) for r in teachers) == [("kinematic", 5, 1), ("pybullet", 3, 1)]
    assert len({r["section"] for r in rows}) == 2
    assert sum(r["family"] == "human" for r in rows) == 2  # the reference beside each


def test_decision_modes_are_separate_rows():
    records = [*session_records("layered_rf", "reach", n=4, decision="argmax"),
               *session_records("layered_rf", "reach", n=5, decision="sample"), human_record("reach")]
    rows = _teacher_rows(leaderboard_rows(records, **FAST))
    assert sorted((r["decision"], r["n_sessions"]) for r in rows) == [("argmax", 4), ("sample", 5)]


def test_humans_of_another_dataset_are_not_the_reference():
    records = [*session_records("layered_rf", "reach", n=4), human_record("reach", sha="f" * 64)]
    rows = leaderboard_rows(records, **FAST)
    assert len(rows) == 1 and rows[0]["realism"] is None and rows[0]["n_human"] == 0
    assert rows[0]["p_success"] is None and rows[0]["success_rate"] is not None


def test_the_same_records_and_seed_give_the_same_bytes_whatever_their_order(built, tmp_path):
    records, out, paths = built
    shuffled = list(records)
    random.Random(4).shuffle(shuffled)
    again = build_leaderboard(shuffled, tmp_path, seed=0, **FAST)
    for kind in ("md", "csv", "json", "html", "fig4", "fig5"):
        assert again[kind].read_bytes() == paths[kind].read_bytes(), kind


def test_another_seed_changes_the_intervals_not_the_estimates(built):
    records, _, paths = built
    other = leaderboard_rows(records, seed=1, **FAST)
    a, b = _teacher_rows(paths["rows"]), _teacher_rows(other)
    assert [r["realism"] for r in a] == [r["realism"] for r in b]
    assert [r["interventions_ci_low"] for r in a] != [r["interventions_ci_low"] for r in b]
    assert [r["realism_ci_low"] for r in a] != [r["realism_ci_low"] for r in b]


def test_load_records_reads_a_run_folder(tmp_path):
    store = RecordStore(tmp_path)
    records = [*session_records("none", "reach", n=3, family="scripted", decision="scripted"), human_record("reach")]
    for rec in records:
        store.add(rec)
    store.consolidate()
    assert load_records(tmp_path) == sorted(records, key=lambda r: r["key"])


# --------------------------------------------------------------------------- figures and terminal


def test_figures_plot_the_learned_teachers_by_default_and_the_named_ones_on_request(built):
    records, _, paths = built
    groups = group_sessions(records)
    score_groups(groups, **FAST)  # fills Group.row: the default order is by realism
    default = select_series(groups)
    assert [s[0] for s in default] == ["human_like", "layered_rf"]
    assert [s[0] for s in select_series(groups, teachers=["oracle", "none"])] == ["oracle", "none"]
    assert len(select_series(groups, max_teachers=1)) == 1


def test_scripted_only_runs_still_get_figures(tmp_path):
    records = [*session_records("oracle", "reach", n=4, family="scripted", decision="scripted"), human_record("reach")]
    paths = build_leaderboard(records, tmp_path, **FAST)
    assert paths["fig5"].read_bytes()[:4] == b"\x89PNG"


def test_print_tables_shows_every_section_and_teacher(built):
    _, _, paths = built
    console = Console(record=True, width=250)
    print_tables(paths["rows"], console)
    text = console.export_text()
    for task in TASKS:
        assert f"{task} v1 · kinematic" in text
    for teacher in ("human_like v1", "layered_rf v1", "oracle v1", "none v1"):
        assert teacher in text
    assert sum(line.lstrip().startswith("— human ") for line in text.splitlines()) == len(TASKS)


def test_print_tables_fit_a_100_column_terminal_without_breaking_a_number(built):
    import re

    _, _, paths = built
    console = Console(record=True, width=100)
    print_tables(paths["rows"], console)
    lines = console.export_text().splitlines()
    assert max(len(line.rstrip()) for line in lines) <= 100
    rows = [line for line in lines if re.match(r"\s*(\d+(–\d+)?|—) \S", line)]
    assert rows, "no table row printed"
    for line in rows:  # the realism interval is whole on its row: "0.54 [.42,.59]"
        assert re.search(r"\d\.\d\d \[-?\.?\d*\.?\d+,-?\d*\.?\d+\]", line), line


def test_print_tables_accepts_rows_read_back_from_json(built):
    _, _, paths = built
    console = Console(record=True, width=250)
    print_tables(json.loads(paths["json"].read_text(encoding="utf-8")), console)
    assert "layered_rf v1" in console.export_text()
