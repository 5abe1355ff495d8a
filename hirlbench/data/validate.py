"""Schema v1 validation: coerce a table's columns to their kinds and check every rule.

:func:`load_dataset` is the one way a dataset file enters hirlbench: read, coerce, validate.
A violation raises :class:`DatasetError` with one sentence naming the file, the column, the
rule and the first offending rows with their values, numbered as in the file::

    Invalid dataset runs.csv: column 'action' must be an integer from 0 to 5, but 2 of 40 rows
    break this rule — line 5: 7; line 12: -1 (CSV line numbers; the header is line 1).

CSV rows are numbered by file line (data row ``i``, counting from 0, is line ``i + 2``); Parquet
rows and in-memory frames by 0-based row position. The first violated rule is reported, with
up to :data:`MAX_SHOWN` offending rows. Extra columns are kept untouched.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, NoReturn

import numpy as np
import pandas as pd

from hirlbench.data.errors import DatasetError
from hirlbench.data.io import CSV_SUFFIXES, FORMAT_ATTR, read_table
from hirlbench.data.schema import COLUMNS, REQUIRED_COLUMNS
from hirlbench.sim.teaching import N_ACTIONS
from hirlbench.sim.teaching import LABELS

__all__ = ["DatasetError", "MAX_SHOWN", "coerce", "load_dataset", "validate"]

#: offending rows listed in an error message
MAX_SHOWN = 5

RowNumbering = Literal["csv", "row"]
SESSION = "session_id"
_BOOL_WORDS = {"true": True, "false": False, "1": True, "0": False, "1.0": True, "0.0": False}


def load_dataset(path: str | Path, known_tasks: Iterable[str] | None = None) -> pd.DataFrame:
    """Read a Parquet/CSV dataset, coerce its columns to schema v1 and validate it.

    Returns the typed frame: str columns as ``str``, ints as ``int64``, floats as ``float64``,
    ``episode_success`` as ``bool``, ``feedback_value`` as nullable ``Int64`` and ``demo_id`` as
    ``str`` with missing values. Raises :class:`DatasetError` on the first violated rule.
    """
    raw = read_table(path)
    ctx = _Context(str(path), len(raw), _numbering(raw, str(path), None))
    typed = _coerce(raw, ctx)
    _check_rules(typed, ctx, known_tasks)
    return typed


def validate(
    df: pd.DataFrame,
    source: str,
    known_tasks: Iterable[str] | None = None,
    *,
    numbering: RowNumbering | None = None,
) -> None:
    """Check ``df`` against every rule of schema v1; raise :class:`DatasetError` naming ``source``.

    ``df`` may be raw (as read from a file) or already typed. ``numbering`` says how rows are
    numbered in messages: ``"csv"`` (file lines, header = line 1) or ``"row"`` (0-based
    position); by default it follows the format :func:`read_table` recorded, else the suffix
    of ``source``, else ``"row"``. ``known_tasks``: when given, every ``task`` must be one of them.
    """
    ctx = _Context(source, len(df), _numbering(df, source, numbering))
    _check_rules(_coerce(df, ctx), ctx, known_tasks)


def validate_block(
    df: pd.DataFrame,
    source: str,
    known_tasks: Iterable[str] | None,
    *,
    numbering: RowNumbering,
    offset: int,
    span: str,
) -> pd.DataFrame:
    """:func:`validate` on a block of whole sessions starting at file row ``offset``; returns it typed.

    Messages number rows as in the whole file and describe the block's rows as ``span``.
    """
    ctx = _Context(source, len(df), numbering, offset, span)
    typed = _coerce(df, ctx)
    _check_rules(typed, ctx, known_tasks)
    return typed


def coerce(df: pd.DataFrame, source: str, *, numbering: RowNumbering | None = None) -> pd.DataFrame:
    """The schema columns of ``df`` converted to their kinds (a new frame; extra columns kept).

    Raises :class:`DatasetError` when a required column is missing or a value does not fit its
    kind (an integer column may hold whole floats such as ``3.0`` but not ``2.5``; a boolean
    column accepts True/False, true/false and 1/0). Only types are checked here.
    """
    return _coerce(df, _Context(source, len(df), _numbering(df, source, numbering)))


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class _Context:
    source: str
    rows: int
    numbering: RowNumbering
    offset: int = 0  #: rows of the file before this block (validation in blocks: hirlbench.data.stream)
    span: str = ""  #: how the block's rows are named in messages, e.g. "rows read so far"

    def row(self, position: int) -> str:
        position += self.offset
        return f"line {position + 2}" if self.numbering == "csv" else f"row {position}"

    @property
    def convention(self) -> str:
        if self.numbering == "csv":
            return "CSV line numbers; the header is line 1"
        return "0-based row numbers"

    def fail(
        self,
        column: str,
        rule: str,
        positions: Sequence[int] | np.ndarray,
        describe: Callable[[int], str],
        note: str = "",
    ) -> NoReturn:
        """Raise the one-sentence error for ``rule`` broken at ``positions`` (all of them)."""
        positions = np.asarray(positions, dtype=np.int64)
        shown = "; ".join(f"{self.row(int(i))}: {describe(int(i))}" for i in positions[:MAX_SHOWN])
        more = len(positions) - MAX_SHOWN
        if more > 0:
            shown += f"; and {more} more"
        verb = "breaks" if len(positions) == 1 else "break"
        rows = f"{self.rows} rows" if not self.span else f"{self.rows:,} {self.span}"
        raise DatasetError(
            f"Invalid dataset {self.source}: column '{column}' {rule}, but {len(positions)} of "
            f"{rows} {verb} this rule — {shown} ({self.convention}){note}."
        )

    def fail_file(self, what: str) -> NoReturn:
        raise DatasetError(f"Invalid dataset {self.source}: {what}.")


def _numbering(df: pd.DataFrame, source: str, explicit: RowNumbering | None) -> RowNumbering:
    if explicit is not None:
        return explicit
    fmt = df.attrs.get(FORMAT_ATTR)
    if fmt is None:
        fmt = "csv" if Path(source).suffix.lower() in CSV_SUFFIXES else "parquet"
    return "csv" if fmt == "csv" else "row"


def _show(value: Any) -> str:
    """A cell as it reads in a message: strings quoted, missing values as 'empty'."""
    if value is None or value is pd.NA or (isinstance(value, float) and math.isnan(value)):
        return "empty"
    if isinstance(value, str):
        return repr(value) if value.strip() else "empty"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, (float, np.floating)):
        return f"{float(value):g}" if math.isfinite(value) else str(float(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    return repr(value)


def _cells(series: pd.Series) -> Callable[[int], str]:
    values = series.to_numpy(dtype=object)
    return lambda i: _show(values[i])


def _where(mask: pd.Series | np.ndarray) -> np.ndarray:
    arr = mask.to_numpy(dtype=bool, na_value=False) if isinstance(mask, pd.Series) else mask
    return np.flatnonzero(arr)


# --------------------------------------------------------------------------- coercion


def _coerce(df: pd.DataFrame, ctx: _Context) -> pd.DataFrame:
    if not isinstance(df, pd.DataFrame):
        raise DatasetError(f"Invalid dataset {ctx.source}: expected a table, got {type(df).__name__}.")
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        names = ", ".join(f"'{c}'" for c in missing)
        ctx.fail_file(
            f"{'column' if len(missing) == 1 else 'columns'} {names} "
            f"{'is' if len(missing) == 1 else 'are'} missing (schema v1 requires "
            f"{', '.join(REQUIRED_COLUMNS)})"
        )
    dupes = sorted({str(c) for c in df.columns[df.columns.duplicated()]})
    if dupes:
        ctx.fail_file(f"column {', '.join(repr(c) for c in dupes)} appears more than once")
    out = df.reset_index(drop=True).copy()
    for name, kind in COLUMNS.items():
        out[name] = _COERCERS[kind](out[name], name, ctx)
    out.attrs = dict(df.attrs)
    return out


def _is_blank(series: pd.Series) -> pd.Series:
    blank = series.isna()
    if series.dtype == object or pd.api.types.is_string_dtype(series.dtype):
        text = series.astype("str")
        blank |= text.str.strip().eq("").fillna(False)
    return blank


def _as_text(series: pd.Series, name: str, ctx: _Context, required: bool = True) -> pd.Series:
    blank = _is_blank(series)
    if required and blank.any():
        ctx.fail(name, "must not be empty", _where(blank), _cells(series))
    text = series.astype("str")
    return text.mask(blank) if not required else text


def _optional_text(series: pd.Series, name: str, ctx: _Context) -> pd.Series:
    return _as_text(series, name, ctx, required=False)


def _numbers(series: pd.Series, name: str, ctx: _Context, what: str) -> pd.Series:
    """float64 values of a numeric-looking column; non-numbers and booleans are errors."""
    if pd.api.types.is_bool_dtype(series.dtype):
        ctx.fail(name, f"must hold {what}", np.arange(len(series)), _cells(series), note="; found booleans")
    if pd.api.types.is_numeric_dtype(series.dtype):
        return series.astype("float64")
    values = pd.to_numeric(series.astype("str").str.strip(), errors="coerce")
    is_bool = series.map(lambda v: isinstance(v, (bool, np.bool_))).astype(bool)
    bad = (values.isna() & ~_is_blank(series)) | is_bool
    if bad.any():
        ctx.fail(name, f"must hold {what}", _where(bad), _cells(series))
    return values.astype("float64")


def _as_int(series: pd.Series, name: str, ctx: _Context, required: bool = True) -> pd.Series:
    what = "an integer on every row" if required else "integers where it is not empty"
    if required and pd.api.types.is_integer_dtype(series.dtype) and not series.isna().any():
        return series.astype("int64")
    values = _numbers(series, name, ctx, what)
    blank = values.isna()
    finite = values.fillna(0.0)
    bad = ~blank & ((values != np.floor(values)) | ~np.isfinite(finite) | (finite.abs() >= 2.0**63))
    if required:
        bad |= blank
    if bad.any():
        ctx.fail(name, f"must hold {what}", _where(bad), _cells(series))
    if required:
        return values.astype("int64")
    return values.astype("Int64")


def _optional_int(series: pd.Series, name: str, ctx: _Context) -> pd.Series:
    return _as_int(series, name, ctx, required=False)


def _as_float(series: pd.Series, name: str, ctx: _Context) -> pd.Series:
    what = "a finite number on every row"
    values = _numbers(series, name, ctx, what)
    bad = ~np.isfinite(values.to_numpy(dtype=float, na_value=np.nan))
    if bad.any():
        ctx.fail(name, f"must hold {what}", np.flatnonzero(bad), _cells(series))
    return values


def _as_bool(series: pd.Series, name: str, ctx: _Context) -> pd.Series:
    if pd.api.types.is_bool_dtype(series.dtype) and not series.isna().any():
        return series.astype("bool")
    words = series.astype("str").str.strip().str.lower().map(_BOOL_WORDS)
    bad = words.isna() | series.isna()
    if bad.any():
        ctx.fail(name, "must hold true or false on every row (True/False, true/false or 1/0)",
                 _where(bad), _cells(series))
    return words.astype("bool")


_COERCERS = {
    "str": _as_text,
    "label": _as_text,
    "optional-str": _optional_text,
    "int": _as_int,
    "optional-int": _optional_int,
    "float": _as_float,
    "bool": _as_bool,
}


# --------------------------------------------------------------------------- rules


def _check_rules(d: pd.DataFrame, ctx: _Context, known_tasks: Iterable[str] | None) -> None:
    """Every value rule of schema v1 on a typed frame, in a fixed order; the first failure raises."""
    if len(d) == 0:
        ctx.fail_file("the table has no data rows")
    _check_values(d, ctx)
    is_demo = (d["label"] == "demonstration").to_numpy()
    is_fb = (d["label"] == "feedback").to_numpy()
    _check_interventions(d, ctx, is_demo, is_fb)
    _check_sessions(d, ctx, known_tasks)
    _check_order(d, ctx)
    _check_budgets(d, ctx, is_demo, is_fb)


def _check_values(d: pd.DataFrame, ctx: _Context) -> None:
    bad = ~d["label"].isin(LABELS)
    if bad.any():
        choices = ", ".join(f"'{v}'" for v in LABELS)
        ctx.fail("label", f"must be one of {choices}", _where(bad), _cells(d["label"]))
    action = d["action"]
    bad = (action < 0) | (action >= N_ACTIONS)
    if bad.any():
        ctx.fail("action", f"must be an integer from 0 to {N_ACTIONS - 1}", _where(bad), _cells(action))
    for name in ("episode", "step"):
        bad = d[name] < 1
        if bad.any():
            ctx.fail(name, "must be at least 1 (counting starts at 1)", _where(bad), _cells(d[name]))
    for name in ("cum_demo_steps", "cum_feedback", "demo_budget", "feedback_budget",
                 "t_episode", "t_session", "distance_to_goal"):
        bad = d[name] < 0
        if bad.any():
            ctx.fail(name, "must not be negative", _where(bad), _cells(d[name]))


def _check_interventions(d: pd.DataFrame, ctx: _Context, is_demo: np.ndarray, is_fb: np.ndarray) -> None:
    fv = d["feedback_value"]
    has_fv = fv.notna().to_numpy()
    ok_fv = fv.isin([1, -1]).to_numpy(dtype=bool, na_value=False)
    bad = is_fb & ~ok_fv
    if bad.any():
        ctx.fail("feedback_value", "must be +1 or -1 on every row whose label is 'feedback'",
                 np.flatnonzero(bad), _cells(fv))
    bad = ~is_fb & has_fv
    if bad.any():
        ctx.fail("feedback_value", "must be empty on rows whose label is not 'feedback'",
                 np.flatnonzero(bad), _with_label(fv, d["label"]))
    demo_id = d["demo_id"]
    has_id = demo_id.notna().to_numpy()
    bad = is_demo & ~has_id
    if bad.any():
        ctx.fail("demo_id", "must name the demonstration on every row whose label is 'demonstration'",
                 np.flatnonzero(bad), _with_label(demo_id, d["label"]))
    bad = ~is_demo & has_id
    if bad.any():
        ctx.fail("demo_id", "must be empty on rows whose label is not 'demonstration'",
                 np.flatnonzero(bad), _with_label(demo_id, d["label"]))


def _with_label(series: pd.Series, label: pd.Series) -> Callable[[int], str]:
    values = series.to_numpy(dtype=object)
    labels = label.to_numpy(dtype=object)
    return lambda i: f"{_show(values[i])} with label {_show(labels[i])}"


def _check_sessions(d: pd.DataFrame, ctx: _Context, known_tasks: Iterable[str] | None) -> None:
    """Per session: one participant, one task, fixed budgets; tasks known when a list is given."""
    if known_tasks is not None:
        known = sorted(set(known_tasks))
        bad = ~d["task"].isin(known)
        if bad.any():
            unknown = str(d["task"][bad].iloc[0])
            close = difflib.get_close_matches(unknown, known, n=1)
            hint = f"; did you mean '{close[0]}' for '{unknown}'?" if close else ""
            ctx.fail("task", f"must name a known task (one of {', '.join(known) or 'none'}{hint})",
                     _where(bad), _cells(d["task"]))
    sessions = d[SESSION].to_numpy(dtype=object)
    by_session = d.groupby(SESSION, sort=False)
    for name, what in (("participant_id", "participant"), ("task", "task"),
                       ("demo_budget", "demonstration budget"), ("feedback_budget", "feedback budget")):
        first = by_session[name].transform("first")
        bad = d[name] != first
        if bad.any():
            values = d[name].to_numpy(dtype=object)
            firsts = first.to_numpy(dtype=object)
            ctx.fail(
                name,
                f"must hold one {what} per session_id",
                _where(bad),
                lambda i: f"{_show(values[i])} in session {_show(sessions[i])}, "
                f"which started with {_show(firsts[i])}",
            )


def _check_order(d: pd.DataFrame, ctx: _Context) -> None:
    """Within a session, rows are in time order: episodes never go back, steps strictly increase."""
    keys = [SESSION, "episode", "step"]
    sessions = d[SESSION].to_numpy(dtype=object)
    episodes = d["episode"].to_numpy()
    steps = d["step"].to_numpy()
    dup = d.duplicated(keys, keep="first")
    if dup.any():
        first = pd.Series(np.arange(len(d))).groupby([d[k] for k in keys], sort=False).transform("first")
        firsts = first.to_numpy()
        ctx.fail(
            "step",
            "must be unique within each (session_id, episode)",
            _where(dup),
            lambda i: f"session {_show(sessions[i])}, episode {episodes[i]}, step {steps[i]} "
            f"repeats {ctx.row(int(firsts[i]))}",
        )
    prev_episode = d.groupby(SESSION, sort=False)["episode"].shift()
    _fail_after(ctx, "episode", "must never decrease within a session_id (rows in time order)",
                (d["episode"] < prev_episode).fillna(False), prev_episode,
                lambda i, before: f"episode {episodes[i]} after episode {before} in session {_show(sessions[i])}")
    prev_step = d.groupby([SESSION, "episode"], sort=False)["step"].shift()
    _fail_after(ctx, "step", "must strictly increase within each (session_id, episode) in file order",
                (d["step"] <= prev_step).fillna(False), prev_step,
                lambda i, before: f"step {steps[i]} after step {before} in session {_show(sessions[i])}, "
                f"episode {episodes[i]}")
    _check_gaps(d, ctx, sessions, episodes, steps, prev_episode, prev_step)
    last_of_episode = ~d.duplicated([SESSION, "episode"], keep="last")
    bad = d["episode_success"] & ~last_of_episode
    if bad.any():
        ctx.fail(
            "episode_success",
            "may be true only on the last row of its episode",
            _where(bad),
            lambda i: f"true at step {steps[i]} of session {_show(sessions[i])}, episode {episodes[i]}, "
            "which has later rows",
        )


def _check_gaps(d, ctx: _Context, sessions, episodes, steps, prev_episode: pd.Series, prev_step: pd.Series) -> None:
    """No episode and no step is missing: episodes count 1, 2, 3 ... and steps 1, 2, 3 ... without gaps.

    A gap (episode 1 then 7) would inflate the attempts derived from the rows; a missing step
    would shorten an episode's time.
    """
    _check_counting(
        ctx, "episode", "must count 1, 2, 3 ... within a session_id without gaps", episodes, prev_episode,
        lambda i: f"session {_show(sessions[i])} starts at episode {episodes[i]}",
        lambda i, before: f"episode {episodes[i]} after episode {before} in session {_show(sessions[i])}",
    )
    _check_counting(
        ctx, "step", "must count 1, 2, 3 ... within each (session_id, episode) without missing steps", steps, prev_step,
        lambda i: f"episode {episodes[i]} of session {_show(sessions[i])} starts at step {steps[i]}",
        lambda i, before: f"step {steps[i]} after step {before} in session {_show(sessions[i])}, episode {episodes[i]}",
    )


def _fail_after(ctx: _Context, column: str, rule: str, bad: pd.Series, previous: pd.Series,
                describe: Callable[[int, str], str]) -> None:
    """Fail ``column`` at the ``bad`` rows, each described with the previous row's value."""
    if bad.any():
        before = previous.to_numpy(dtype=object)
        ctx.fail(column, rule, _where(bad), lambda i: describe(i, _show(before[i])))


def _check_counting(ctx: _Context, column: str, rule: str, values: np.ndarray, previous: pd.Series,
                    starts_wrong: Callable[[int], str], skips: Callable[[int, int], str]) -> None:
    """``values`` start at 1 where ``previous`` is missing and otherwise grow by at most 1 from it."""
    first = previous.isna().to_numpy()
    before = previous.to_numpy(dtype=float, na_value=np.nan)
    bad = (first & (values != 1)) | (~first & (values > before + 1))
    if bad.any():
        ctx.fail(column, rule, np.flatnonzero(bad), lambda i: starts_wrong(i) if first[i] else skips(i, int(before[i])))


def _check_budgets(d: pd.DataFrame, ctx: _Context, is_demo: np.ndarray, is_fb: np.ndarray) -> None:
    """Counts never exceed budgets (an intervention row needs budget left) and never decrease."""
    sessions = d[SESSION].to_numpy(dtype=object)
    for cum, budget, own, what in (
        ("cum_demo_steps", "demo_budget", is_demo, "demonstration"),
        ("cum_feedback", "feedback_budget", is_fb, "feedback"),
    ):
        c = d[cum].to_numpy()
        b = d[budget].to_numpy()
        bad = (c > b) | (own & (c >= b))
        if bad.any():
            ctx.fail(
                cum,
                f"must stay within {budget} (and below it on {what} rows, whose own step counts)",
                np.flatnonzero(bad),
                lambda i: f"{c[i]} with {budget} {b[i]}"
                + (f" on a {what} row" if own[i] else ""),
            )
    for cum in ("cum_demo_steps", "cum_feedback"):
        prev = d.groupby(SESSION, sort=False)[cum].shift()
        bad = (d[cum] < prev).fillna(False)
        if bad.any():
            c = d[cum].to_numpy()
            p = prev.to_numpy(dtype=object)
            ctx.fail(
                cum,
                "must never decrease within a session_id",
                _where(bad),
                lambda i: f"{c[i]} after {_show(p[i])} in session {_show(sessions[i])}",
            )
