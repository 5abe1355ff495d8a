"""Compiled decision models: forests in the exact kernel equal scikit-learn bit for bit; ONNX elsewhere."""

from __future__ import annotations

import inspect
import os
import pickle
import subprocess
import sys
import warnings

import numpy as np
import pytest
from sklearn.ensemble import ExtraTreesClassifier, RandomForestClassifier
from sklearn.tree import DecisionTreeClassifier

from hirlbench.fit.compile import CompiledModel, CompileError, check_equal, compile_model
from hirlbench.data.catalog import open_dataset
from hirlbench.data.features import compute_features
from hirlbench.fit.evaluate import fit_teacher_model, label_codes
from hirlbench.fit.kernel import ForestKernel
from hirlbench.plugin.manager import get_registry
from hirlbench.plugin.registry import resolve

REG = get_registry()
#: every built-in learned teacher whose stages are scikit-learn / imbalanced-learn forests
FOREST_TEACHERS = [s.name for s in REG.items("teachers") if s.family == "learned" and s.name.endswith("rf")]


@pytest.fixture(scope="module")
def bundled():
    """The bundled dataset's feature rows and labels (every row a model is trained on in a run)."""
    frame = open_dataset().frame
    return frame, compute_features(frame), label_codes(frame)


def _fit(name, frame, **params):
    spec = REG.teacher(name)
    accepted = inspect.signature(resolve(spec.factory)).parameters
    small = {"n_estimators": 8} if "n_estimators" in accepted else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fit_teacher_model(spec, frame, params={**small, **params}, seed=0)


def test_the_forest_teachers_are_all_found():
    assert {"flat_rf", "layered_rf", "balanced_rf", "smote_flat_rf", "smote_layered_rf"} <= set(FOREST_TEACHERS)


@pytest.mark.parametrize("name", FOREST_TEACHERS)
def test_forest_teachers_decide_exactly_as_the_fitted_model_on_every_training_row(name, bundled):
    frame, X, _ = bundled
    model = _fit(name, frame)
    compiled = compile_model(model, X_check=X)
    assert compiled.exact and set(compiled.backends) <= {"kernel", "constant"} and "kernel" in compiled.backends
    np.testing.assert_array_equal(compiled.predict_proba(X), model.predict_proba(X))  # bit for bit
    labels = model.predict(X)
    np.testing.assert_array_equal(compiled.decide_labels(X), labels)
    np.testing.assert_array_equal(compiled.predict_labels(compiled.predict_proba(X), X), labels)
    # one row at a time (the one-row path walks trees in lock-step instead of rows)
    for i in np.random.default_rng(0).choice(len(X), 40, replace=False):
        x = X[i : i + 1]
        assert compiled.predict_proba(x).tobytes() == model.predict_proba(x).tobytes()
        assert compiled.predict_label(compiled.predict_proba(x), x) == labels[i]
        assert compiled.decide_labels(x)[0] == labels[i]
    assert compiled.guarded_rows == 0  # no row was handed to the fitted model


@pytest.mark.parametrize("name,params,kind", [("layered_rf", {}, "weighted"), ("flat_rf", {}, "weighted"),
                                               ("layered_rf", {"decision": "staged"}, "staged")])
def test_a_tuned_model_compiles_its_calibration_and_rule_exactly(bundled, name, params, kind):
    frame, X, y = bundled
    model = _fit(name, frame, **params)
    assert model.calibrator_ is not None and model.decision_rule()[0] == kind
    compiled = compile_model(model, X_check=X)
    assert compiled.exact and not compiled._fused and compiled.rule is not None
    # the forests, the calibration map and the rule in one kernel call (kernel.rule_decide)
    assert compiled._rule_post is not None
    assert compiled.predict_proba(X).tobytes() == model.predict_proba(X).tobytes()
    labels = model.predict(X)
    np.testing.assert_array_equal(compiled.decide_labels(X), labels)
    np.testing.assert_array_equal([compiled.decide_labels(X[i : i + 1])[0] for i in range(0, len(X), 97)], labels[::97])
    assert compiled.content == "model"


def test_a_personalised_model_compiles_its_people(bundled):
    frame, X, _ = bundled
    model = _fit("personal_layered_rf", frame)
    compiled = compile_model(model, X_check=X[:2000])
    assert compiled.person_effects is model.person_effects_ and len(compiled.person_effects) == frame["participant_id"].nunique()
    assert compiled.population_proba(X[:500]).tobytes() == model.population_proba(X[:500]).tobytes()


def test_the_staged_layered_rule_is_exact_too(bundled):
    frame, X, _ = bundled
    model = _fit("layered_rf", frame, decision="staged")
    compiled = compile_model(model, X_check=X)
    assert compiled.exact and compiled.staged
    labels = model.predict(X)
    np.testing.assert_array_equal(compiled.decide_labels(X), labels)
    np.testing.assert_array_equal([compiled.decide_labels(X[i : i + 1])[0] for i in range(300)], labels[:300])
    assert compiled.guarded_rows == 0


@pytest.mark.slow
def test_the_default_layered_forest_decides_exactly_on_the_runs_training_rows(bundled):
    """The main job's model (100 unpruned trees per stage) on every row it is fitted on."""
    frame, X, _ = bundled
    model = _fit("layered_rf", frame, n_estimators=100)
    compiled = compile_model(model, X_check=X)
    assert compiled.exact and compiled.guarded_rows == 0
    np.testing.assert_array_equal(compiled.decide_labels(X), model.predict(X))


def _threshold_rows(forest, n_features, rng):
    """Rows sitting on, and one float32 step either side of, the forest's thresholds."""
    thr = np.concatenate([t.tree_.threshold[t.tree_.children_left >= 0] for t in forest.estimators_])
    t32 = thr.astype(np.float32)
    near = np.concatenate([t32, np.nextafter(t32, np.float32(np.inf)), np.nextafter(t32, np.float32(-np.inf)), thr])
    rows = rng.normal(size=(len(near), n_features))
    rows[np.arange(len(near)), rng.integers(0, n_features, len(near))] = near
    return rows


@pytest.mark.parametrize(
    "estimator",
    [
        RandomForestClassifier(n_estimators=7, random_state=0),
        ExtraTreesClassifier(n_estimators=5, random_state=0),  # random float64 thresholds
        RandomForestClassifier(n_estimators=3, max_leaf_nodes=40, random_state=0),  # best-first node order
        RandomForestClassifier(n_estimators=4, class_weight="balanced", min_samples_leaf=3, random_state=0),
        DecisionTreeClassifier(random_state=0),
    ],
    ids=["random_forest", "extra_trees", "best_first", "class_weight", "one_tree"],
)
def test_kernel_probabilities_equal_scikit_learns_on_and_beside_every_threshold(estimator):
    rng = np.random.default_rng(1)
    X = rng.normal(size=(400, 5)) * np.array([1, 10, 1e-3, 100, 1])
    y = (X[:, 0] + rng.normal(size=400) > 0).astype(int) + (X[:, 1] > 5)
    estimator.fit(X, y)
    kernel = ForestKernel(estimator)
    forest = estimator if hasattr(estimator, "estimators_") else type("F", (), {"estimators_": [estimator]})
    big = np.finfo(np.float32).max  # the extreme finite rows: -FLT_MAX's key is the smallest above every leaf key
    rows = np.vstack([X, _threshold_rows(forest, 5, rng), -np.zeros((1, 5)), np.zeros((1, 5)),
                      np.full((1, 5), -big), np.full((1, 5), big), np.array([[-big, big, -big, big, -big]])])
    for batch in (rows, rows[:3], rows[:1], rows[:9]):
        assert kernel(batch).tobytes() == estimator.predict_proba(batch).tobytes()


def test_a_forests_leaves_key_one_table_of_its_distinct_value_rows_below_every_finite_key():
    from hirlbench.fit.kernel import LEAF_KEY, MAX_LEAF_ROWS, float_keys

    rng = np.random.default_rng(5)
    X = rng.normal(size=(300, 4))
    y = (X[:, 0] + rng.normal(size=300) > 0).astype(int) + (X[:, 1] > 0.5)
    for forest in (RandomForestClassifier(n_estimators=6, random_state=0),  # pure leaves: a handful of rows
                   RandomForestClassifier(n_estimators=6, min_samples_leaf=4, random_state=0)):  # mixed leaves
        forest.fit(X, y)
        kernel = ForestKernel(forest)
        leaf_rows = np.concatenate([t.tree_.value[t.tree_.children_left < 0, 0, :] for t in forest.estimators_])
        distinct = {r.tobytes() for r in leaf_rows}
        assert len(kernel.val) == len(distinct) and {r.tobytes() for r in kernel.val} == distinct
        is_leaf = np.concatenate([t.tree_.children_left < 0 for t in forest.estimators_])
        keys = kernel.nodes[:, 0].astype(np.int64)
        assert (keys[is_leaf] >= LEAF_KEY).all() and (keys[is_leaf] - LEAF_KEY < len(kernel.val)).all()
        # each leaf's row is its own tree_.value row, bit for bit
        assert kernel.val[keys[is_leaf] - LEAF_KEY].tobytes() == np.ascontiguousarray(leaf_rows).tobytes()
    assert LEAF_KEY + MAX_LEAF_ROWS <= int(float_keys(np.float32(-np.finfo(np.float32).max)))


def test_a_row_with_nan_is_refused_like_the_fitted_model_refuses_it(bundled):
    frame, X, _ = bundled
    model = _fit("flat_rf", frame)
    compiled = compile_model(model)
    bad = X[:3].copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError):
        model.predict_proba(bad)
    with pytest.raises(ValueError, match="row 1"):
        compiled.predict_proba(bad)


def test_models_without_a_kernel_keep_onnx_with_the_guard(bundled):
    frame, X, _ = bundled
    model = _fit("logistic", frame)
    compiled = compile_model(model, X_check=X)
    assert not compiled.exact and compiled.backends == ("onnx",)
    np.testing.assert_array_equal(compiled.decide_labels(X), model.predict(X))


def test_an_exact_model_that_differs_by_one_bit_is_refused(bundled):
    frame, X, _ = bundled
    model = _fit("flat_rf", frame)
    compiled = CompiledModel(model)
    compiled.stage.kernel.val = np.nextafter(compiled.stage.kernel.val, 2.0)  # every leaf one ulp off
    with pytest.raises(CompileError, match="differs"):
        check_equal(model, compiled, X[:200])


def test_a_compiled_forest_survives_pickling_for_worker_processes(bundled):
    frame, X, _ = bundled
    compiled = compile_model(_fit("layered_rf", frame))
    again = pickle.loads(pickle.dumps(compiled))
    np.testing.assert_array_equal(again.predict_proba(X[:50]), compiled.predict_proba(X[:50]))
    np.testing.assert_array_equal(again.decide_labels(X), compiled.decide_labels(X))
    # an exact model leaves its fitted reference behind (workers never read it); the parent keeps it
    assert again.reference is None and compiled.reference is not None


def test_a_model_with_an_onnx_stage_keeps_its_reference_when_pickled(bundled):
    frame, X, _ = bundled
    compiled = compile_model(_fit("logistic", frame))
    again = pickle.loads(pickle.dumps(compiled))
    assert again.reference is not None  # the guard hands rows near a boundary to it
    np.testing.assert_array_equal(again.decide_labels(X), compiled.decide_labels(X))


@pytest.mark.slow
def test_kernels_are_cached_in_their_own_directory(tmp_path):
    code = (
        "import numpy as np; from sklearn.tree import DecisionTreeClassifier;"
        "from hirlbench.fit.kernel import ForestKernel;"
        "X = np.random.default_rng(0).normal(size=(50, 3)); y = (X[:, 0] > 0).astype(int);"
        "ForestKernel(DecisionTreeClassifier().fit(X, y))(X)"
    )
    env = {**os.environ, "HIRLBENCH_KERNEL_CACHE": str(tmp_path)}
    subprocess.run([sys.executable, "-c", code], check=True, env=env)
    assert list(tmp_path.rglob("*forest_proba*.nbi")) and list(tmp_path.rglob("*.nbc"))


def _walk_in_chunks(kernel, rows, n_rows, stop):
    """The kernel's walk with early stop ``stop`` over ``rows`` in chunks of ``n_rows``: (sums or probabilities, decided)."""
    from hirlbench.fit.kernel import LANES, _keys, _walk

    out = np.empty((len(rows), kernel.n_classes))
    decided = np.zeros(len(rows), bool)
    for s in range(0, len(rows), n_rows):
        chunk = rows[s : s + n_rows]
        xs, _ = _keys(chunk, -(-len(chunk) // LANES) * LANES)
        _walk(xs, len(chunk), *kernel.args, out[s : s + n_rows], decided[s : s + n_rows], stop)
    return out, decided


@pytest.mark.parametrize("n_rows", [1, 3, 500])
def test_stage1_stops_early_only_where_none_is_certain(bundled, n_rows):
    from hirlbench.fit.kernel import NONE_CERTAIN

    frame, X, _ = bundled
    model = _fit("paper_layered_rf", frame, n_estimators=40)  # the unpruned forests: early stops happen
    compiled = compile_model(model)
    rows = X[np.random.default_rng(2).choice(len(X), 500, replace=False)]
    p1_ref = model.stage1_.predict_proba(rows)
    out, decided = _walk_in_chunks(compiled.stage1.kernel, rows, n_rows, NONE_CERTAIN)
    assert 0.2 < decided.mean() < 1.0  # it does stop early, and not everywhere
    assert (p1_ref[decided, 1] < 0.5).all()  # only where the fitted model says "none"
    np.testing.assert_array_equal(out[~decided], p1_ref[~decided])  # the rest bit for bit
    np.testing.assert_array_equal(compiled.decide_labels(rows), model.predict(rows))


@pytest.mark.parametrize("n_rows", [1, 3, 500])
def test_a_flat_forest_stops_a_row_only_once_its_argmax_is_certain(bundled, n_rows):
    from hirlbench.fit.kernel import ARGMAX_CERTAIN

    frame, X, _ = bundled
    model = _fit("paper_flat_rf", frame, n_estimators=40)
    compiled = compile_model(model)
    assert compiled._fused
    rows = X[np.random.default_rng(3).choice(len(X), 500, replace=False)]
    proba = model.estimator_.predict_proba(rows)
    out, decided = _walk_in_chunks(compiled.stage.kernel, rows, n_rows, ARGMAX_CERTAIN)
    assert 0.2 < decided.mean() < 1.0  # it does stop early, and not everywhere
    np.testing.assert_array_equal(out[decided].argmax(axis=1), proba[decided].argmax(axis=1))
    np.testing.assert_array_equal(out[~decided], proba[~decided])  # the rest bit for bit
    labels = np.concatenate([compiled.decide_labels(rows[s : s + n_rows]) for s in range(0, len(rows), n_rows)])
    np.testing.assert_array_equal(labels, model.predict(rows))


def test_a_batch_walks_each_distinct_row_once_and_every_copy_gets_its_answer(bundled):
    """Lock-step batches repeat rows (sessions in the same situation): each distinct row is walked once,
    and every copy gets the fitted model's answer bit for bit, wherever it sits in the batch."""
    from hirlbench.fit.kernel import LANES, _distinct, _keys

    frame, X, _ = bundled
    rng = np.random.default_rng(4)
    few = X[rng.choice(len(X), 5, replace=False)]
    flat = _fit("flat_rf", frame)
    models = (flat, _fit("paper_flat_rf", frame, n_estimators=40), _fit("paper_layered_rf", frame, n_estimators=40))
    compiled = [compile_model(m) for m in models]
    assert compiled[1]._fused and compiled[2]._fused  # the one-call decisions (_forest_decide, _layered_decide)
    for k in (1, 5):  # fewer distinct rows than LANES (single-row walks) among many rows
        rows = np.vstack([few[:k][rng.integers(0, k, 300)], X[rng.choice(len(X), 40 * (k > 1), replace=False)]])
        rows = rows[rng.permutation(len(rows))]
        xs, _ = _keys(rows, -(-len(rows) // LANES) * LANES)
        first, inv = _distinct(xs, len(rows))
        assert len(first) == len(np.unique(xs[: len(rows)], axis=0))  # one per distinct key row
        np.testing.assert_array_equal(xs[first][inv], xs[: len(rows)])  # each row's representative is equal to it
        assert compiled[0].stage.kernel(rows).tobytes() == flat.estimator_.predict_proba(rows).tobytes()
        for model, c in zip(models, compiled):
            np.testing.assert_array_equal(c.decide_labels(rows), model.predict(rows))
