"""Schema v1 validation and dataset IO: every rule rejects a broken table, naming column and row."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hirlbench.data.io import read_table, sha256_file, write_table
from hirlbench.data.schema import REQUIRED_COLUMNS
from hirlbench.data.validate import MAX_SHOWN, DatasetError, load_dataset, validate
from hirlbench.sim.session import SessionConfig, run_session
from hirlbench.sim.teaching import Demonstration, Feedback

SPS = 0.5  # simulated seconds per step in the hand-built sessions


def session_rows(
    session_id: str,
    participant_id: str,
    task: str,
    episodes: list[str],
    *,
    demo_budget: int = 150,
    feedback_budget: int = 75,
) -> list[dict]:
    """Rows of one session in schema v1, written as one string per episode.

    One character per step: ``n`` nothing, ``d`` a demonstration step (consecutive ``d`` form
    one demonstration), ``+``/``-`` feedback good/bad. A trailing ``!`` means the episode's last
    step reached the goal. Counts and times describe the moment before each step, as session.py.
    """
    rows: list[dict] = []
    cum_demo = cum_fb = demos = session_step = 0
    for episode, spec in enumerate(episodes, start=1):
        success = spec.endswith("!")
        steps = spec.rstrip("!")
        cum_reward = 0.0
        for step, char in enumerate(steps, start=1):
            session_step += 1
            label = {"n": "none", "d": "demonstration", "+": "feedback", "-": "feedback"}[char]
            if char == "d" and (step == 1 or steps[step - 2] != "d"):
                demos += 1
            rows.append(
                {
                    "participant_id": participant_id,
                    "session_id": session_id,
                    "task": task,
                    "episode": episode,
                    "step": step,
                    "t_episode": (step - 1) * SPS,
                    "t_session": (session_step - 1) * SPS,
                    "state_key": f"({step},0,0)",
                    "action": session_step % 6,
                    "reward": -1.0,
                    "cum_reward": cum_reward,
                    "distance_to_goal": round(max(0.3 - 0.05 * (step - 1), 0.0), 6),
                    "label": label,
                    "feedback_value": {"+": 1, "-": -1}.get(char),
                    "demo_id": f"{session_id}-d{demos}" if char == "d" else None,
                    "cum_demo_steps": cum_demo,
                    "cum_feedback": cum_fb,
                    "demo_budget": demo_budget,
                    "feedback_budget": feedback_budget,
                    "episode_success": success and step == len(steps),
                }
            )
            cum_reward -= 1.0
            cum_demo += char == "d"
            cum_fb += char in "+-"
    return rows


def make_frame(*sessions: list[dict]) -> pd.DataFrame:
    """A typed schema-v1 frame (as session.py builds it) from :func:`session_rows` outputs."""
    frame = pd.DataFrame([row for rows in sessions for row in rows], columns=list(REQUIRED_COLUMNS))
    frame["feedback_value"] = frame["feedback_value"].astype("Int64")
    frame["demo_id"] = frame["demo_id"].astype("str")
    return frame


def valid_frame() -> pd.DataFrame:
    """Three sessions, two participants, two tasks; 28 rows, 5 demonstration and 4 feedback rows.

    s1 is Done in episode 2; s2 reaches the goal only by a demonstration (so Time); s3 is Time.
    """
    return make_frame(
        session_rows("s1", "p1", "reach", ["nnddn+n-", "nn+n!"]),
        session_rows("s2", "p1", "sequential", ["nnnn", "nddd!"]),
        session_rows("s3", "p2", "reach", ["n-nn", "nnnn"]),
    )


# ----------------------------------------------------------------------------- helpers

TASKS = ("reach", "reach_obstacle", "sequential")
N_ROWS = len(valid_frame())
# positions in valid_frame(): s1 = rows 0-11, s2 = rows 12-19, s3 = rows 20-27
S1, S2, S3 = range(0, 12), range(12, 20), range(20, 28)


def row_label(position: int, fmt: str) -> str:
    return f"line {position + 2}" if fmt == "csv" else f"row {position}"


def assert_names(message: str, source: str, column: str, rows: list[int], fmt: str) -> None:
    """The message names the file, the column, and the first offending rows (and no other row)."""
    assert source in message
    assert f"column '{column}'" in message
    for position in rows[:MAX_SHOWN]:
        assert re.search(rf"\b{row_label(position, fmt)}:", message), (row_label(position, fmt), message)
    shown = re.findall(r"\b(?:line|row) (\d+):", message)
    assert len(shown) == min(len(rows), MAX_SHOWN)
    if len(rows) > MAX_SHOWN:
        assert f"and {len(rows) - MAX_SHOWN} more" in message
    assert f"{len(rows)} of {N_ROWS} rows" in message


def as_object(df: pd.DataFrame, column: str) -> pd.DataFrame:
    df[column] = df[column].astype(object)
    return df


def setcell(column: str, position: int, value):
    def mutate(df: pd.DataFrame) -> pd.DataFrame:
        df = as_object(df, column)
        df.loc[position, column] = value
        return df

    return mutate


def setrows(column: str, positions, value):
    def mutate(df: pd.DataFrame) -> pd.DataFrame:
        df = as_object(df, column)
        df.loc[list(positions), column] = value
        return df

    return mutate


def reorder(order):
    def mutate(df: pd.DataFrame) -> pd.DataFrame:
        return df.iloc[list(order)].reset_index(drop=True)

    return mutate


def save(df: pd.DataFrame, path) -> None:
    """Write a (possibly corrupted) frame; object columns become text so Parquet can hold them."""
    df = df.copy()
    for name in df.columns:
        if df[name].dtype == object:
            df[name] = df[name].map(lambda v: None if v is None or v is pd.NA or v != v else str(v)).astype("str")
    write_table(df, path)


# (id, mutation, column, offending positions) — each breaks exactly one rule of schema v1
RULES = [
    ("label-unknown", setcell("label", 4, "demo"), "label", [4]),
    ("label-empty", setcell("label", 4, None), "label", [4]),
    ("action-out-of-range", setcell("action", 4, 7), "action", [4]),
    ("action-negative", setcell("action", 9, -1), "action", [9]),
    ("action-not-whole", setcell("action", 4, 2.5), "action", [4]),
    ("action-not-a-number", setcell("action", 4, "left"), "action", [4]),
    ("episode-zero", setrows("episode", range(0, 8), 0), "episode", list(range(0, 8))),
    ("step-zero", setcell("step", 0, 0), "step", [0]),
    ("reward-missing", setcell("reward", 3, None), "reward", [3]),
    ("t_session-infinite", setcell("t_session", 3, float("inf")), "t_session", [3]),
    ("distance-negative", setcell("distance_to_goal", 3, -0.1), "distance_to_goal", [3]),
    ("participant-empty", setcell("participant_id", 2, None), "participant_id", [2]),
    ("success-not-bool", setcell("episode_success", 2, "maybe"), "episode_success", [2]),
    ("feedback-missing-on-feedback-row", setcell("feedback_value", 5, None), "feedback_value", [5]),
    ("feedback-not-plus-minus-one", setcell("feedback_value", 5, 2), "feedback_value", [5]),
    ("feedback-on-none-row", setcell("feedback_value", 0, 1), "feedback_value", [0]),
    ("demo-id-missing", setcell("demo_id", 2, None), "demo_id", [2]),
    ("demo-id-on-none-row", setcell("demo_id", 0, "s1-d9"), "demo_id", [0]),
    ("step-order", reorder([1, 0, *range(2, 28)]), "step", [1]),
    ("step-duplicate", setcell("step", 1, 1), "step", [1]),
    ("episode-order", reorder([*range(0, 20), *range(24, 28), *range(20, 24)]), "episode", [24]),
    ("success-not-last-row", setcell("episode_success", 8, True), "episode_success", [8]),
    ("demo-budget-exceeded", setrows("demo_budget", S1, 1), "cum_demo_steps", list(range(3, 12))),
    ("feedback-budget-exceeded", setrows("feedback_budget", S1, 1), "cum_feedback", list(range(7, 12))),
    ("cum-demo-decreases", setcell("cum_demo_steps", 6, 1), "cum_demo_steps", [6]),
    ("cum-feedback-decreases", setcell("cum_feedback", 11, 0), "cum_feedback", [11]),
    ("two-participants-in-session", setcell("participant_id", 5, "p9"), "participant_id", [5]),
    ("two-tasks-in-session", setcell("task", 18, "reach"), "task", [18]),
    ("budget-changes-in-session", setcell("demo_budget", 5, 100), "demo_budget", [5]),
    ("unknown-task", setrows("task", S2, "sequencial"), "task", list(S2)),
]


# ----------------------------------------------------------------------------- valid data


def test_valid_frame_passes_and_round_trips_through_both_formats(tmp_path):
    frame = valid_frame()
    validate(frame, "memory", TASKS)
    for name in ("data.csv", "data.parquet"):
        write_table(frame, tmp_path / name)
        loaded = load_dataset(tmp_path / name, TASKS)
        pd.testing.assert_frame_equal(loaded, frame, check_dtype=True)


def test_loaded_columns_have_schema_dtypes(tmp_path):
    write_table(valid_frame(), tmp_path / "data.csv")
    loaded = load_dataset(tmp_path / "data.csv")
    assert loaded["episode"].dtype == np.int64
    assert loaded["t_session"].dtype == np.float64
    assert loaded["episode_success"].dtype == bool
    assert str(loaded["feedback_value"].dtype) == "Int64"
    assert loaded["feedback_value"].dropna().tolist() == [1, -1, 1, -1]
    assert loaded["demo_id"].isna().sum() == N_ROWS - 5


def test_csv_accepts_whole_floats_and_boolean_spellings(tmp_path):
    frame = valid_frame()
    spelled = frame.astype({"episode": float, "action": float})
    true_words, false_words = ["true", "1", "TRUE"], ["false", "0", "False", "FALSE"]
    spelled["episode_success"] = [
        (true_words if success else false_words)[i % (3 if success else 4)]
        for i, success in enumerate(frame["episode_success"])
    ]
    path = tmp_path / "spelled.csv"
    spelled.to_csv(path, index=False)
    assert ",3.0," in path.read_text() and ",FALSE" in path.read_text()
    loaded = load_dataset(path)
    assert loaded["episode_success"].tolist() == frame["episode_success"].tolist()
    assert loaded["action"].tolist() == frame["action"].tolist()


def test_numeric_looking_ids_stay_text(tmp_path):
    frame = valid_frame()
    frame["participant_id"] = frame["participant_id"].map({"p1": "007", "p2": "12"})
    write_table(frame, tmp_path / "ids.csv")
    assert set(load_dataset(tmp_path / "ids.csv")["participant_id"]) == {"007", "12"}


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_extra_columns_are_kept(tmp_path, fmt):
    frame = valid_frame()
    frame["gaze_x"] = np.linspace(0.0, 1.0, N_ROWS)
    frame["note"] = ["ok"] * N_ROWS
    write_table(frame, tmp_path / f"extra.{fmt}")
    loaded = load_dataset(tmp_path / f"extra.{fmt}")
    assert list(loaded.columns[-2:]) == ["gaze_x", "note"]
    np.testing.assert_allclose(loaded["gaze_x"], frame["gaze_x"])
    assert loaded["note"].tolist() == ["ok"] * N_ROWS


# ----------------------------------------------------------------------------- every rule


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
@pytest.mark.parametrize(("mutate", "column", "rows"), [r[1:] for r in RULES], ids=[r[0] for r in RULES])
def test_each_rule_is_enforced_naming_file_column_and_rows(tmp_path, fmt, mutate, column, rows):
    path = tmp_path / f"broken.{fmt}"
    save(mutate(valid_frame()), path)
    with pytest.raises(DatasetError) as info:
        load_dataset(path, known_tasks=TASKS)
    assert_names(str(info.value), str(path), column, rows, fmt)


@pytest.mark.parametrize(("mutate", "column", "rows"), [r[1:] for r in RULES], ids=[r[0] for r in RULES])
def test_each_rule_is_enforced_on_an_in_memory_frame(mutate, column, rows):
    with pytest.raises(DatasetError) as info:
        validate(mutate(valid_frame()), "generated rows", known_tasks=TASKS)
    assert_names(str(info.value), "generated rows", column, rows, "row")


def test_message_is_one_sentence_with_values_and_convention(tmp_path):
    path = tmp_path / "runs.csv"
    frame = setcell("action", 4, 7)(setcell("action", 11, 9)(valid_frame()))
    save(frame, path)
    with pytest.raises(DatasetError) as info:
        load_dataset(path)
    assert str(info.value) == (
        f"Invalid dataset {path}: column 'action' must be an integer from 0 to 5, but 2 of 28 rows "
        "break this rule — line 6: 7; line 13: 9 (CSV line numbers; the header is line 1)."
    )


def test_unknown_task_suggests_the_closest_name():
    with pytest.raises(DatasetError, match=r"did you mean 'sequential' for 'sequencial'\?"):
        validate(setrows("task", S2, "sequencial")(valid_frame()), "x", known_tasks=TASKS)


def test_unknown_tasks_are_not_checked_without_a_task_list():
    validate(setrows("task", S2, "my_lab_task")(valid_frame()), "x", known_tasks=None)


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_missing_column_is_named(tmp_path, fmt):
    path = tmp_path / f"short.{fmt}"
    write_table(valid_frame().drop(columns=["reward", "demo_id"]), path)
    with pytest.raises(DatasetError, match=r"columns 'reward', 'demo_id' are missing") as info:
        load_dataset(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_header_only_table_is_rejected(tmp_path, fmt):
    path = tmp_path / f"empty.{fmt}"
    write_table(valid_frame().iloc[:0], path)
    with pytest.raises(DatasetError, match="no data rows") as info:
        load_dataset(path)
    assert str(path) in str(info.value)


# ----------------------------------------------------------------------------- not a table


JUNK = {
    "binary.csv": bytes(range(256)) * 8,
    "binary.parquet": bytes(range(256)) * 8,
    "binary.dat": b"\x89PNG\r\n\x1a\n" + bytes(200),
    "broken.parquet": b"PAR1" + b"\x01\x02\x03" * 50 + b"PAR1",
    "latin1.csv": "participant_id,task\ncafé,reach\n".encode("latin-1"),
    "utf16.csv": "participant_id,task\np1,reach\n".encode("utf-16"),
    "ragged.csv": b"a,b\n1,2\n3,4,5,6\n",
    "blank.csv": b"\n\n\n",
}


@pytest.mark.parametrize("name", sorted(JUNK))
def test_a_file_that_is_not_a_table_gives_a_dataset_error(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(JUNK[name])
    with pytest.raises(DatasetError) as info:
        load_dataset(path)
    message = str(info.value)
    assert str(path) in message
    assert "\n" not in message and "Traceback" not in message


def test_wrong_encoding_names_the_byte_and_line(tmp_path):
    path = tmp_path / "latin1.csv"
    path.write_bytes(JUNK["latin1.csv"])
    with pytest.raises(DatasetError, match=r"not UTF-8 text: byte 0xe9 .*\(line 2\)"):
        read_table(path)


@pytest.mark.parametrize(
    ("make", "needle"),
    [
        (lambda p: p, "does not exist"),
        (lambda p: (p.mkdir(), p)[1], "is a directory"),
        (lambda p: (p.write_bytes(b""), p)[1], "is empty"),
    ],
    ids=["missing", "directory", "empty"],
)
def test_missing_directory_and_empty_paths_give_a_dataset_error(tmp_path, make, needle):
    path = make(tmp_path / "data.csv")
    with pytest.raises(DatasetError, match=needle) as info:
        read_table(path)
    assert str(path) in str(info.value)


def test_format_is_sniffed_when_the_suffix_says_nothing(tmp_path):
    frame = valid_frame()
    write_table(frame, tmp_path / "a.parquet")
    write_table(frame, tmp_path / "a.csv")
    (tmp_path / "a.parquet").rename(tmp_path / "pq.data")
    (tmp_path / "a.csv").rename(tmp_path / "csv.data")
    for name in ("pq.data", "csv.data"):
        pd.testing.assert_frame_equal(load_dataset(tmp_path / name), frame)


# ----------------------------------------------------------------------------- writing


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_writes_are_byte_identical(tmp_path, fmt):
    frame = valid_frame()
    write_table(frame, tmp_path / f"a.{fmt}")
    write_table(frame.copy(), tmp_path / f"b.{fmt}")
    write_table(load_dataset(tmp_path / f"a.{fmt}"), tmp_path / f"c.{fmt}")
    digests = {sha256_file(tmp_path / f"{n}.{fmt}") for n in "abc"}
    assert len(digests) == 1


def test_parquet_bytes_do_not_depend_on_the_text_dtype(tmp_path):
    frame = valid_frame()  # demo_id as "str"; session.py builds it as "string"
    other = frame.astype({"demo_id": "string", "label": "string"})
    write_table(frame, tmp_path / "a.parquet")
    write_table(other, tmp_path / "b.parquet")
    assert sha256_file(tmp_path / "a.parquet") == sha256_file(tmp_path / "b.parquet")


def test_parquet_has_no_index_column(tmp_path):
    frame = valid_frame().iloc[5:]  # a non-default index must not be written
    write_table(frame, tmp_path / "a.parquet")
    assert list(read_table(tmp_path / "a.parquet").columns) == list(REQUIRED_COLUMNS)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "data.parquet"
    write_table(valid_frame(), path)
    before = sha256_file(path)
    bad = valid_frame()
    bad["mixed"] = [object()] * N_ROWS  # pyarrow cannot convert this
    with pytest.raises(Exception):
        write_table(bad, path)
    assert sha256_file(path) == before
    assert [p.name for p in tmp_path.iterdir()] == ["data.parquet"]


def test_write_refuses_an_unknown_suffix(tmp_path):
    with pytest.raises(DatasetError, match=r"\.parquet, \.pq or \.csv"):
        write_table(valid_frame(), tmp_path / "data.xlsx")


# ----------------------------------------------------------------------------- property

_BASE = valid_frame()
_FEEDBACK_ROWS = np.flatnonzero(_BASE["label"] == "feedback")

bad_label = st.text(max_size=12).filter(lambda s: s not in ("none", "demonstration", "feedback"))
bad_action = st.one_of(
    st.integers().filter(lambda a: not 0 <= a <= 5),
    st.floats(allow_nan=True, allow_infinity=True).filter(lambda a: not float(a).is_integer() or not 0 <= a <= 5),
    st.sampled_from(["up", "", "3x", None]),
)
bad_feedback = st.one_of(
    st.integers().filter(lambda v: v not in (1, -1)),
    st.floats(allow_nan=False).filter(lambda v: v not in (1.0, -1.0)),
    st.sampled_from(["good", "yes"]),
)


@st.composite
def corruptions(draw):
    column = draw(st.sampled_from(["label", "action", "feedback_value"]))
    if column == "feedback_value" and draw(st.booleans()):
        position, value = int(draw(st.sampled_from(list(_FEEDBACK_ROWS)))), None
    else:
        position = draw(st.integers(0, N_ROWS - 1))
        value = draw({"label": bad_label, "action": bad_action, "feedback_value": bad_feedback}[column])
    return column, position, value


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corruptions())
def test_any_corrupted_cell_is_rejected_naming_its_column_and_row(corruption):
    column, position, value = corruption
    frame = setcell(column, position, value)(_BASE.copy())
    with pytest.raises(DatasetError) as info:
        validate(frame, "corrupted", known_tasks=TASKS)
    message = str(info.value)
    assert f"column '{column}'" in message
    assert re.search(rf"\brow {position}:", message), message


# ----------------------------------------------------------------------------- session.py rows


class LineEnv:
    """A 1-D corridor of 5 cells; action 0 moves towards the goal, 1 away, the others stay."""

    seconds_per_step = 0.5
    session_time_limit = 30.0
    max_episode_steps = 12
    task_name = "corridor"

    def reset(self, seed=None):
        self.x, self.t = 0, 0
        return self.x, {}

    @property
    def state_key(self) -> str:
        return f"({self.x},)"

    def distance_to_goal(self) -> float:
        return 0.05 * (4 - self.x)

    def optimal_path_length(self) -> int:
        return 4

    def step(self, action):
        self.x = min(4, self.x + 1) if action == 0 else max(0, self.x - 1) if action == 1 else self.x
        self.t += 1
        return self.x, -1.0, self.x == 4, self.t >= self.max_episode_steps and self.x != 4, {}


class BusyTeacher:
    """Demonstrates every 7th session step, judges every 3rd, on small budgets."""

    def reset(self, session_context):
        pass

    def decide(self, ctx):
        if ctx.session_step % 7 == 0:
            return Demonstration([0, 0, 1])
        if ctx.session_step % 3 == 0:
            return Feedback(1 if ctx.learner_action == 0 else -1)
        return None


@pytest.mark.parametrize("seed", [0, 1, 2])  # Done, Done with both budgets spent, Time
def test_rows_of_the_real_session_loop_are_valid_and_agree_with_its_outcome(tmp_path, seed):
    from hirlbench.data.summary import session_table  # tested in test_data_summary.py

    config = SessionConfig(demo_budget=10, feedback_budget=5, eval_episodes=1)
    result = run_session(LineEnv(), BusyTeacher(), seed, config, session_id="s", participant_id="p")
    validate(result.rows, "session rows", known_tasks=["corridor"])
    write_table(result.rows, tmp_path / "rows.csv")
    row = session_table(load_dataset(tmp_path / "rows.csv")).iloc[0]
    outcome = result.outcome
    assert row["outcome"] == outcome["outcome"]
    for name in ("demo_steps", "demonstrations", "feedback", "feedback_positive", "steps", "total_reward"):
        assert row[name] == outcome[name], name
    if outcome["outcome"] == "Done":
        assert row["attempts"] == outcome["attempts"]
        assert row["time_to_completion"] == pytest.approx(outcome["time_to_completion"])
