"""Records at scale: one part per job, a streamed merge and consolidation — the same bytes as the
in-memory merge they replace (docs/benchmark.md, "Scale")."""

from __future__ import annotations

import json
import os
import random
import tracemalloc
from pathlib import Path

import pytest

from hirlbench.errors import RecordConflictError
from hirlbench.run.records import PART_NAME, RecordFileError, RecordStore, dumps
from test_leaderboard import session_records, standard_records


def _records() -> list[dict]:
    """Sessions of four teachers on two tasks, their human and predictive records, and failed sessions."""
    records = standard_records()
    for i, rec in enumerate(session_records("flaky", "reach", n=6, family="scripted", decision="scripted")):
        rec = {k: v for k, v in rec.items() if k not in ("metrics", "trace")}
        records.append({**rec, "kind": "error",
                        "error": {"plugin": "flaky_plugin", "teacher": "flaky", "reason": f"decide raised ({i % 2})",
                                  "message": "boom"}})
    return [json.loads(dumps(r)) for r in records]  # as a store gives them back


def _in_memory_records_file(records: list[dict]) -> bytes:
    """records.jsonl as the store wrote it before streaming: every record loaded, sorted, joined."""
    by_key = {r["key"]: r for r in records}
    return "".join(dumps(by_key[k]) + "\n" for k in sorted(by_key)).encode()


def _write_in_chunks(store: RecordStore, records: list[dict], seed: int = 0) -> None:
    shuffled = list(records)
    rng = random.Random(seed)
    rng.shuffle(shuffled)
    i = 0
    while i < len(shuffled):
        k = rng.randint(1, 40)
        store.add_chunk(shuffled[i:i + k])
        i += k


def test_a_chunk_is_one_part_of_records_sorted_by_key(tmp_path):
    store = RecordStore(tmp_path)
    records = _records()[:30]
    store.add_chunk(list(reversed(records)))
    (part,) = list((tmp_path / "parts").iterdir())
    assert PART_NAME.match(part.name) and part.name.startswith("0000000000-")
    keys = [json.loads(line)["key"] for line in part.read_text().splitlines()]
    assert keys == sorted(r["key"] for r in records)
    store.add(records[0] | {"key": "zzz"})
    assert sorted(p.name[:10] for p in (tmp_path / "parts").iterdir()) == ["0000000000", "0000000001"]
    assert RecordStore(tmp_path)._next_sequence() == 2  # a resumed run goes on counting


def test_consolidating_parts_gives_the_bytes_of_the_in_memory_merge(tmp_path):
    records = _records()
    store = RecordStore(tmp_path)
    _write_in_chunks(store, records)
    assert store.read() == sorted(records, key=lambda r: r["key"])
    assert store.keys() == {r["key"] for r in records if r["kind"] != "error"}
    store.consolidate()
    assert not (tmp_path / "parts").exists()
    assert (tmp_path / "records.jsonl").read_bytes() == _in_memory_records_file(records)


def test_consolidate_hands_the_records_it_writes_to_a_reader_in_the_same_pass(tmp_path):
    records = _records()
    store = RecordStore(tmp_path)
    _write_in_chunks(store, records)
    seen: list[dict] = []
    store.consolidate(lambda it: seen.extend(it))
    assert seen == store.read() == sorted(records, key=lambda r: r["key"])
    # a reader that stops early leaves the rest to be written all the same
    other = RecordStore(tmp_path / "other")
    _write_in_chunks(other, records, seed=1)
    other.consolidate(lambda it: next(it))
    assert (tmp_path / "other" / "records.jsonl").read_bytes() == _in_memory_records_file(records)


def test_a_resume_merges_the_records_file_parts_of_the_old_layout_and_new_chunks(tmp_path):
    import hashlib

    records = _records()
    a, b, c = records[:40], records[40:60], records[60:]
    (tmp_path / "records.jsonl").write_bytes(_in_memory_records_file(a))
    (tmp_path / "parts").mkdir()
    for rec in b:  # a folder left by hirlbench before chunked parts: one <sha1(key)>.json per record
        (tmp_path / "parts" / (hashlib.sha1(rec["key"].encode()).hexdigest() + ".json")).write_text(dumps(rec))
    store = RecordStore(tmp_path)
    _write_in_chunks(store, c)
    assert [r["key"] for r in store.iter_records()] == sorted(r["key"] for r in records)
    store.consolidate()
    assert (tmp_path / "records.jsonl").read_bytes() == _in_memory_records_file(records)


def test_a_later_part_replaces_an_error_record_and_two_different_records_conflict(tmp_path):
    records = _records()
    error = next(r for r in records if r["kind"] == "error")
    rerun = {**next(r for r in records if r["kind"] == "session"), "key": error["key"]}
    store = RecordStore(tmp_path)
    store.add_chunk([error])
    store.add_chunk([rerun])
    assert store.read() == [rerun] and store.keys() == {rerun["key"]}
    store.add_chunk([{**rerun, "wall_time_s": 9.0}])
    with pytest.raises(RecordConflictError, match="two different records have the key"):
        store.read()


def test_a_part_replaces_an_error_record_of_the_records_file_whatever_their_lines(tmp_path):
    """records.jsonl comes first for every key, even where its line number is the higher one."""
    records = _records()
    errors = [r for r in records if r["kind"] == "error"]
    store = RecordStore(tmp_path)
    store.add_chunk(records)
    store.consolidate()
    rerun = [{**next(r for r in records if r["kind"] == "session"), "key": e["key"]} for e in errors]
    store.add_chunk(rerun)
    assert [r for r in store.read() if r["key"] in {e["key"] for e in errors}] == rerun
    store.consolidate()
    store.add_chunk(errors[:1])  # an error after a finished record: refused, as before
    with pytest.raises(RecordConflictError, match="two different records have the key"):
        store.read()


def test_a_part_edited_out_of_key_order_is_an_error_naming_it(tmp_path):
    store = RecordStore(tmp_path)
    store.add_chunk(_records()[:5])
    (part,) = list((tmp_path / "parts").iterdir())
    lines = part.read_text().splitlines()
    part.write_text("\n".join(reversed(lines)) + "\n")
    with pytest.raises(RecordFileError, match=f"{part.name}: line 2 is out of key order"):
        store.read()
    part.write_text("{broken\n")
    with pytest.raises(RecordFileError, match=f"{part.name}: line 1 is not a JSON record"):
        store.read()


def test_a_records_file_put_together_from_two_is_read_as_two_sorted_runs(tmp_path):
    records = _records()
    (tmp_path / "records.jsonl").write_bytes(_in_memory_records_file(records[50:]) + _in_memory_records_file(records[:50]))
    assert RecordStore(tmp_path).read() == sorted(records, key=lambda r: r["key"])


def _open_files() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="counts open files in /proc")
def test_merging_hundreds_of_parts_keeps_at_most_one_of_them_open(tmp_path):
    store = RecordStore(tmp_path)
    records = session_records("none", "reach", n=600, family="scripted", decision="scripted")
    for k in range(0, 600, 2):
        store.add_chunk(records[k:k + 2])
    before = _open_files()
    stream = store.iter_records()
    seen = [next(stream) for _ in range(300)]
    assert _open_files() <= before + 1
    assert len(seen) + sum(1 for _ in stream) == 600


def test_consolidating_holds_a_block_of_each_part_not_every_record(tmp_path):
    store = RecordStore(tmp_path)
    records = [{**r, "padding": "x" * 2500} for r in session_records("none", "reach", n=3000, family="scripted",
                                                                     decision="scripted")]
    for k in range(0, 3000, 250):
        store.add_chunk(records[k:k + 250])
    size = sum(p.stat().st_size for p in (tmp_path / "parts").iterdir())
    del records
    tracemalloc.start()
    try:
        store.consolidate()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert size > 10_000_000 and peak < size / 10, (size, peak)


def test_outdir_recognises_the_parts_the_store_writes(tmp_path):
    from hirlbench.run import outdir
    assert outdir._PART_RE.pattern == PART_NAME.pattern
    store = RecordStore(tmp_path)
    store.add_chunk(_records()[:3])
    (tmp_path / outdir.MARKER).write_text("{}")
    outdir.check_output_folder(tmp_path)  # no "holds files hirlbench did not write"


# --------------------------------------------------------------------------- the scale store


def test_the_scale_store_replicates_sessions_with_distinct_keys_seeds_and_folds():
    from scale_store import chunks

    templates = []
    for i, rec in enumerate(session_records("none", "reach", n=4, family="scripted", decision="scripted")):
        templates.append({**rec, "fold": {"index": i % 2, "folds": 2}, "seeds": {"root": 0, "session_index": i,
                                                                                "spawn_key": [7, i]}})
    made = [r for chunk in chunks(templates, 11, 3) for r in chunk]
    assert sorted(r["seeds"]["session_index"] for r in made) == list(range(11))
    assert len({r["key"] for r in made}) == 11 and all(r["key"].endswith(f"{r['seeds']['session_index']:04d}") for r in made)
    assert all(r["fold"]["index"] == r["seeds"]["session_index"] % 2 == r["seeds"]["spawn_key"][-1] % 2 for r in made)
    assert all(r["metrics"] == templates[r["seeds"]["session_index"] % 4]["metrics"] for r in made)
