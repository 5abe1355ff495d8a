"""The published leaderboards are generated from their committed records, never edited by hand."""

from __future__ import annotations

from pathlib import Path

import pytest

from hirlbench.report.leaderboard import build_leaderboard, gather_records, load_records

FOLDER = Path(__file__).resolve().parents[1] / "leaderboards"
NEWEST = max(FOLDER.glob("hirl-v*"), key=lambda p: int(p.name.split("-v")[1]))


@pytest.mark.slow  # minutes: every bootstrap and classifier test redone from the records and step rows
def test_the_newest_published_tables_rebuild_byte_for_byte_from_their_records(tmp_path):
    records = load_records(NEWEST)
    assert len(records) > 1000
    build_leaderboard(gather_records(records, steps=NEWEST), tmp_path, seed=0)  # steps/: the events realism reads
    for name in ("leaderboard.md", "leaderboard.csv", "leaderboard.json", "leaderboard.html"):
        assert (tmp_path / name).read_bytes() == (NEWEST / name).read_bytes(), name


def test_older_leaderboards_keep_their_records_and_say_they_are_superseded():
    older = [p for p in FOLDER.glob("hirl-v*") if p != NEWEST]
    assert older
    for folder in older:
        assert len(load_records(folder)) > 1000
        assert NEWEST.name in (folder / "SUPERSEDED.md").read_text()
