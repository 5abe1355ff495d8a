"""The fit cache (hirlbench.fit.cache): the same fit is loaded, not refitted; anything it depends on changes the key."""

from __future__ import annotations

import numpy as np
import pytest
from predictive_data import make_frame

import hirlbench.fit.evaluate as evaluate
from hirlbench.fit import cache
from hirlbench.fit.evaluate import fit_and_score
from hirlbench.plugin.manager import get_registry

FAST = {"n_estimators": 10}


@pytest.fixture(scope="module")
def frame():
    return make_frame(n_participants=6, sessions_per_participant=1, episodes_per_session=3, seed=0)


@pytest.fixture
def counted(monkeypatch, tmp_path):
    """Fits counted; the cache in a fresh folder."""
    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    calls = []
    real = evaluate._fit_one

    def fit_one(*args):
        calls.append(1)
        return real(*args)

    monkeypatch.setattr(evaluate, "_fit_one", fit_one)
    return calls


def _same(a, b):
    return a[0] == b[0] and all(
        np.array_equal(x.predict_proba(np.eye(6)), y.predict_proba(np.eye(6))) for x, y in zip(a[1], b[1]))


def test_a_second_identical_fit_is_loaded_and_gives_the_same_record_and_models(frame, counted, tmp_path):
    spec = get_registry().teacher("flat_rf")
    first = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3)
    assert len(counted) == 3 and len(list((tmp_path / "cache" / "fits").glob("*.pkl"))) == 3
    second = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3)
    assert len(counted) == 3  # nothing refitted
    assert _same(first, second)  # fit_seconds too: an entry keeps the seconds of the fit that made it


@pytest.mark.parametrize("change", ["seed", "params", "rows", "teacher"])
def test_whatever_the_fit_depends_on_changes_the_key(frame, counted, change):
    spec = get_registry().teacher("flat_rf")
    fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3)
    assert len(counted) == 3
    if change == "seed":
        fit_and_score(spec, frame, "decision", 1, params=FAST, folds=3)
    elif change == "params":
        fit_and_score(spec, frame, "decision", 0, params={"n_estimators": 11}, folds=3)
    elif change == "rows":
        other = frame.copy()
        other["t_session"] += 1.0
        fit_and_score(spec, other, "decision", 0, params=FAST, folds=3)
    else:
        fit_and_score(get_registry().teacher("smote_flat_rf"), frame, "decision", 0, params=FAST, folds=3)
    assert len(counted) > 3


def test_off_keeps_nothing_and_a_damaged_entry_is_refitted_to_the_same_numbers(frame, counted, monkeypatch, tmp_path):
    spec = get_registry().teacher("flat_rf")
    monkeypatch.setenv("HIRLBENCH_CACHE", "off")
    off = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3)
    assert not (tmp_path / "cache").exists() and len(counted) == 3
    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3)
    for entry in (tmp_path / "cache" / "fits").glob("*.pkl"):
        entry.write_bytes(b"not a pickle")
    again = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3)
    assert len(counted) == 9
    assert off[0] | {"fit_seconds": 0} == again[0] | {"fit_seconds": 0}
    assert _same((off[0] | {"fit_seconds": 0}, off[1]), (again[0] | {"fit_seconds": 0}, again[1]))


def test_folds_fitted_in_parallel_equal_folds_fitted_one_after_another(frame, monkeypatch):
    monkeypatch.setenv("HIRLBENCH_CACHE", "off")  # both really fit
    spec = get_registry().teacher("flat_rf")
    one = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3)
    two = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3, n_jobs=2)
    assert _same((one[0] | {"fit_seconds": 0}, one[1]), (two[0] | {"fit_seconds": 0}, two[1]))


def test_an_entry_too_large_is_not_kept(frame, monkeypatch, tmp_path):
    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(cache, "MAX_ENTRY_BYTES", 10)
    fit_and_score(get_registry().teacher("flat_rf"), frame, "decision", 0, params=FAST, folds=3)
    assert not list((tmp_path / "cache" / "fits").glob("*.pkl"))


def test_folds_compiled_where_they_were_fitted_equal_folds_compiled_here(frame, monkeypatch):
    from hirlbench.fit.compile import CompiledModel, compile_model

    monkeypatch.setenv("HIRLBENCH_CACHE", "off")
    spec = get_registry().teacher("flat_rf")
    X = np.random.default_rng(0).random((200, 6))
    for n_jobs in (1, 2):
        fit = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3, n_jobs=n_jobs, compile_check=True)
        assert len(fit.compiled) == 3 and all(isinstance(c, CompiledModel) for c in fit.compiled)
        for model, compiled in zip(fit.models, fit.compiled):
            here = compile_model(model)
            assert np.array_equal(compiled.predict_proba(X), here.predict_proba(X))
            assert np.array_equal(compiled.decide_labels(X), here.decide_labels(X))
    assert fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3).compiled is None


def test_a_loaded_fit_loads_its_compiled_folds_instead_of_compiling_them_again(frame, monkeypatch, tmp_path):
    from hirlbench.fit.compile import CompiledModel, compile_model

    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    spec = get_registry().teacher("flat_rf")
    X = np.random.default_rng(1).random((200, 6))
    first = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3, compile_check=True)
    assert len(list((tmp_path / "cache" / "outputs").glob("*.pkl"))) == 3
    calls = []
    monkeypatch.setattr(evaluate, "fold_outputs", lambda *a, **k: calls.append(1))
    again = fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3, compile_check=True)
    assert not calls  # nothing predicted, compiled or checked: all loaded
    assert again.record == first.record
    for model, compiled, was in zip(again.models, again.compiled, first.compiled):
        assert isinstance(compiled, CompiledModel) and compiled.reference is model  # the loaded fit, as compiled
        here = compile_model(model)
        for got in (compiled, was):
            assert np.array_equal(got.predict_proba(X), here.predict_proba(X))
            assert np.array_equal(got.decide_labels(X), here.decide_labels(X))
    # other test rows (another protocol's split of the same training rows) or no compile: other entries
    monkeypatch.undo()
    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    assert fit_and_score(spec, frame, "decision", 0, params=FAST, folds=3).compiled is None
    assert len(list((tmp_path / "cache" / "outputs").glob("*.pkl"))) == 6


def test_a_whole_frame_fit_is_kept_and_loaded_equal(frame, monkeypatch, tmp_path):
    """fit_teacher_model (``hirlbench bench``'s fits, the paper protocol's): the same fit loaded."""
    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    spec = get_registry().teacher("flat_rf")
    X = np.random.default_rng(2).random((100, 6))
    first = evaluate.fit_teacher_model(spec, frame, params=FAST, seed=2)
    calls = []
    monkeypatch.setattr(evaluate, "fit_with_groups", lambda *a: calls.append(1))
    again = evaluate.fit_teacher_model(spec, frame, params=FAST, seed=2)
    assert not calls and again is not first
    assert np.array_equal(again.predict_proba(X), first.predict_proba(X))
    evaluate.fit_teacher_model(spec, frame, params=FAST, seed=3)  # another seed: fitted
    assert calls == [1]


def _same_values(a, b) -> bool:
    """Equal field by field, arrays by dtype, shape and value (two pickles of equal objects may
    differ in how they share dtype objects: a model sent back from a worker is one)."""
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same_values(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_same_values(x, y) for x, y in zip(a, b))
    if hasattr(a, "__dict__") and not isinstance(a, type):
        return type(a) is type(b) and _same_values(vars(a), vars(b))
    return a == b or (a != a and b != b)


def test_fold_content_policies_are_kept_per_dataset_and_folds_and_loaded_equal(frame, monkeypatch, tmp_path):
    from hirlbench.fit.deploy import content_policies, fold_content_policies

    monkeypatch.setenv("HIRLBENCH_CACHE", str(tmp_path / "cache"))
    people = sorted(frame["participant_id"].astype(str).unique())
    folds = [people[:3], people[3:]]
    who = frame["participant_id"].astype(str)
    want = [content_policies(frame[~who.isin(held)]) for held in folds]
    built = fold_content_policies(frame, folds, "digest-a")
    assert _same_values(built, want)
    kept = sorted((tmp_path / "cache" / "content").glob("*.pkl"))
    assert len(kept) == 2
    stamps = [p.stat().st_mtime_ns for p in kept]
    loaded = fold_content_policies(frame, folds, "digest-a", n_jobs=2)
    assert _same_values(loaded, want)
    assert [p.stat().st_mtime_ns for p in kept] >= stamps and len(list(kept[0].parent.glob("*.pkl"))) == 2  # read, not rebuilt
    fold_content_policies(frame, [people[:2], people[2:]], "digest-a")  # other folds: other entries
    fold_content_policies(frame, folds, "digest-b")  # another dataset: other entries
    assert len(list((tmp_path / "cache" / "content").glob("*.pkl"))) == 6
    assert _same_values(fold_content_policies(frame, folds, "", n_jobs=2), want)  # no digest: built in 2 processes, not kept
    assert not _same_values(want[0], want[1])  # the comparison can fail
    assert len(list((tmp_path / "cache" / "content").glob("*.pkl"))) == 6
