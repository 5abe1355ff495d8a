"""The leaderboard streams a run's records and keeps each session's metrics and trace only — and
writes the bytes of the old path, which held every record whole (docs/benchmark.md, "Scale")."""

from __future__ import annotations

import json

import pytest

from hirlbench.report.leaderboard import build_leaderboard, gather_records, load_records, stream_records
from hirlbench.run.records import RecordStore
from test_leaderboard import FAST, human_record, predictive_record
from test_records_stream import _records, _write_in_chunks


def test_the_streamed_leaderboard_equals_the_one_built_from_whole_records(tmp_path, monkeypatch):
    """The old path (every record loaded whole, groups holding full session records) and the streamed
    one (key order from the store, sessions reduced to metrics and trace) write the same bytes."""
    import hirlbench.report.grouping as grouping

    folder = tmp_path / "run"
    _write_in_chunks(RecordStore(folder), _records())
    streamed = build_leaderboard(stream_records(folder), tmp_path / "streamed", seed=0, **FAST)
    with monkeypatch.context() as m:
        m.setattr(grouping, "_slim", lambda rec: rec)
        whole = build_leaderboard(load_records(folder), tmp_path / "whole", seed=0, **FAST)
    assert any("status" in r for r in json.loads(whole["json"].read_text()))  # the failed rows are in
    for kind in ("md", "csv", "json", "html", "fig4", "fig5"):
        assert streamed[kind].read_bytes() == whole[kind].read_bytes(), kind


def test_gathered_sessions_keep_only_metrics_and_trace():
    gathered = gather_records(_records())
    sessions = [s for g in gathered.groups for s in g.sessions]
    from hirlbench.report.grouping import SESSION_FIELDS

    assert sessions and all(set(s) <= set(SESSION_FIELDS) and {"metrics", "trace"} <= set(s) for s in sessions)
    assert gathered.n_records == len(_records()) and [f["n_failed_sessions"] for f in gathered.failed] == [6]
    assert [p["key"] for p in gathered.predictive] == sorted(p["key"] for p in _records() if p["kind"] == "predictive")


def test_an_iterator_out_of_key_order_is_refused_not_regrouped():
    records = [human_record("reach"), predictive_record("layered_rf", 0.6)]
    with pytest.raises(ValueError, match="records must come in key order"):
        gather_records(iter(sorted(records, key=lambda r: r["key"], reverse=True)))


def test_a_lone_ranked_teacher_gets_what_rank_confidence_gives_one_teacher_without_resampling(monkeypatch):
    import hirlbench_metrics.c2st as realism  # the headline's rank_confidence
    from hirlbench.report.leaderboard import group_sessions, leaderboard_rows
    from test_leaderboard import session_records

    records = [*session_records("layered_rf", "reach", n=12), human_record("reach")]
    (group,) = group_sessions(records)
    (conf,) = realism.rank_confidence([group.sessions], group.human, n_resamples=FAST["realism_resamples"], seed=0)
    calls = []
    real = realism.rank_confidence
    monkeypatch.setattr(realism, "rank_confidence", lambda *a, **k: calls.append(a) or real(*a, **k))
    (row,) = [r for r in leaderboard_rows(records, **FAST) if r["family"] != "human"]
    assert (row["rank_range"], row["p_rank"]) == (str(conf["rank_low"]), round(conf["p_rank"], 3)) == ("1", 1.0)
    assert conf["rank_high"] == 1 and calls == []
    two = [*records, *session_records("oracle", "reach", n=12, family="scripted", decision="scripted")]
    leaderboard_rows(two, **FAST)
    assert len(calls) == 1 and len(calls[0][0]) == 2  # two teachers: resampled as before
