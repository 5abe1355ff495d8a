"""Compiled decision models: one feature row answered in microseconds, identical to the fitted model.

A fitted learned teacher (a flat or layered classifier whose stages are scikit-learn /
imbalanced-learn pipelines, forests, linear models or XGBoost boosters) is compiled stage by
stage. Samplers (SMOTE and friends) act only at fit time and are dropped. A stage that is a
scikit-learn tree or forest of trees (imbalanced-learn's BalancedRandomForest included) runs in
the exact numba kernel of :mod:`hirlbench.fit.kernel`: its probabilities are
scikit-learn's bit for bit, so its labels are too. Every other stage (linear pipelines, XGBoost
boosters) is compiled to ONNX — scikit-learn stages with skl2onnx, XGBoost stages with
onnxmltools — and run by ONNX Runtime on one thread, in float32, with the guard below.
:func:`compile_model` checks the compiled probabilities against the fitted model on the rows it
is given and raises :class:`CompileError` when they differ: no silent fallback to a different
model.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: largest allowed |compiled - fitted| probability of an ONNX stage (ONNX Runtime computes in
#: float32); a model whose stages all run in the exact kernel must match with difference 0
TOLERANCE = 1e-5
#: with an ONNX stage, a row whose compiled probabilities lie this close to a decision boundary
#: is decided by the fitted model itself, so labels are identical to the fitted model's (float32
#: rounding can only move a label across a boundary it is within TOLERANCE of); exact models
#: need no guard
GUARD = 2 * TOLERANCE


class CompileError(RuntimeError):
    """A model could not be compiled, or its compiled predictions differ from the fitted model."""


def _strip_samplers(fitted: Any) -> Any:
    """The predicting part of a fitted stage: imbalanced-learn samplers removed."""
    steps = getattr(fitted, "steps", None)
    if steps is None:
        return fitted
    kept = [(n, s) for n, s in steps if not hasattr(s, "fit_resample")]
    if len(kept) == 1:
        return kept[0][1]
    from sklearn.pipeline import Pipeline

    return Pipeline(kept)


def _sklearn_to_onnx(estimator: Any, n_features: int) -> bytes:
    from skl2onnx import to_onnx

    final = estimator.steps[-1][1] if hasattr(estimator, "steps") else estimator
    onx = to_onnx(
        estimator,
        np.zeros((1, n_features), dtype=np.float32),
        options={id(final): {"zipmap": False}},
        target_opset={"": 17, "ai.onnx.ml": 3},
    )
    return onx.SerializeToString()


def _xgboost_to_onnx(estimator: Any, n_features: int) -> bytes:
    from onnxmltools import convert_xgboost
    from onnxmltools.convert.common.data_types import FloatTensorType

    onx = convert_xgboost(estimator, initial_types=[("input", FloatTensorType([None, n_features]))], target_opset=15)
    return onx.SerializeToString()


class _OnnxStage:
    """A classifier compiled to ONNX; picklable (the runtime session is rebuilt lazily)."""

    def __init__(self, estimator: Any, n_features: int):
        final = estimator.steps[-1][1] if hasattr(estimator, "steps") else estimator
        convert = _xgboost_to_onnx if type(final).__module__.startswith("xgboost") else _sklearn_to_onnx
        try:
            self.model_bytes = convert(estimator, n_features)
        except Exception as exc:
            raise CompileError(f"cannot compile {type(final).__name__} to ONNX: {exc}") from exc
        self._session = None

    def _sess(self):
        if self._session is None:
            import onnxruntime as ort

            opts = ort.SessionOptions()
            opts.intra_op_num_threads = 1
            opts.inter_op_num_threads = 1
            self._session = ort.InferenceSession(self.model_bytes, opts, providers=["CPUExecutionProvider"])
            self._input = self._session.get_inputs()[0].name
            self._output = self._session.get_outputs()[1].name  # [label, probabilities]
        return self._session

    def __call__(self, X: np.ndarray) -> np.ndarray:
        sess = self._sess()
        return sess.run([self._output], {self._input: X.astype(np.float32, copy=False)})[0]

    def __getstate__(self):
        return {"model_bytes": self.model_bytes, "_session": None}

    exact = False
    backend = "onnx"


class _KernelStage:
    """A tree or forest stage in the exact numba kernel (probabilities bit for bit scikit-learn's)."""

    exact = True
    backend = "kernel"

    def __init__(self, estimator: Any):
        from hirlbench.fit.kernel import ForestKernel

        try:
            self.kernel = ForestKernel(estimator)
        except ValueError as exc:
            raise CompileError(f"cannot compile {type(estimator).__name__} to the forest kernel: {exc}") from exc

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return self.kernel(X)


def _has_kernel(estimator: Any) -> bool:
    """A bare scikit-learn classification tree or forest of them (a pipeline's other steps would need transforms)."""
    from sklearn.ensemble import ExtraTreesClassifier, RandomForestClassifier
    from sklearn.tree import DecisionTreeClassifier

    if isinstance(estimator, DecisionTreeClassifier):
        return True
    # imbalanced-learn's BalancedRandomForestClassifier is a RandomForestClassifier (same predict_proba)
    return isinstance(estimator, (RandomForestClassifier, ExtraTreesClassifier)) and all(
        isinstance(t, DecisionTreeClassifier) for t in getattr(estimator, "estimators_", [None])
    )


def _compile_stage(fitted: Any, n_features: int):
    if fitted is None:
        return None
    est = _strip_samplers(fitted)
    final = est.steps[-1][1] if hasattr(est, "steps") else est
    if type(final).__module__.startswith("xgboost") and hasattr(est, "steps"):
        raise CompileError("an XGBoost model inside a pipeline cannot be compiled")
    if _has_kernel(est):
        return _KernelStage(est)
    return _OnnxStage(est, n_features)


def _spread(proba: np.ndarray | None, present: np.ndarray, n_rows: int, n_classes: int) -> np.ndarray:
    """Probabilities over all codes (as the fitted model's stage does for missing classes)."""
    if proba is not None and len(present) == n_classes:
        return proba  # the usual case: every class seen in training, columns already in order
    out = np.zeros((n_rows, n_classes))
    if proba is None:
        if len(present) == 1:
            out[:, present[0]] = 1.0
        else:
            out[:] = 1.0 / n_classes
        return out
    out[:, present] = proba
    return out


class CompiledModel:
    """The compiled counterpart of a fitted flat or layered teacher model.

    ``predict_proba(X)`` gives the three class probabilities; ``predict_labels(proba, X)`` the
    labels the fitted model's ``predict`` gives (the layered model's staged rule where it uses
    one). When every stage runs in the exact forest kernel (``exact``), probabilities and labels
    are the fitted model's bit for bit. Otherwise (an ONNX stage, float32) rows within ``GUARD``
    of a decision boundary are handed to the fitted model, which is kept as the reference
    (``self.reference``), so labels are identical, not just close; ``guarded_rows`` counts them.
    """

    def __init__(self, model: Any, n_features: int | None = None):
        self.reference = model
        if n_features is None:  # the fitted model's own width (12 for the history feature set), else the six
            n_features = int(getattr(model, "n_features_in_", 6))
        self.guarded_rows = 0
        self.kind = "layered" if hasattr(model, "stage1_classes_") else "flat"
        if self.kind == "layered":
            self.stage1 = _compile_stage(model.stage1_, n_features)
            self.stage2 = _compile_stage(model.stage2_, n_features)
            self.classes1 = np.asarray(model.stage1_classes_)
            self.classes2 = np.asarray(model.stage2_classes_)
            self.staged = getattr(model, "decision", "argmax") == "staged"
            stages = (self.stage1, self.stage2)
        elif hasattr(model, "estimator_") and hasattr(model, "trained_classes_"):
            self.stage = _compile_stage(model.estimator_, n_features)
            self.classes = np.asarray(model.trained_classes_)
            self.staged = False
            stages = (self.stage,)
        else:
            raise CompileError(f"cannot compile a {type(model).__name__}: not a hirlbench teacher model")
        #: the post-processing of a tuned model (hirlbench.fit.calibration): the calibrator of the
        #: composed probabilities, the fitted decision rule, the people of a personalised model;
        #: applied by the same functions as the fitted model's, so exactness carries over
        self.calibrator = getattr(model, "calibrator_", None)
        rule = getattr(model, "decision_rule", None)
        self.rule = rule() if callable(rule) else None
        self.person_effects = getattr(model, "person_effects_", None)
        self.content = getattr(model, "content", "model")
        self.features = getattr(model, "features", "paper")  #: the feature set the model reads
        self.demo_content = getattr(model, "demo_content", "lookup")  #: what its demonstrations are
        self._post = self.calibrator is not None or self.rule is not None or self.person_effects is not None
        #: every stage bit-identical to scikit-learn (a constant stage is exact too)
        self.exact = all(s is None or s.exact for s in stages)
        #: how each stage runs: "kernel", "onnx" or "constant"
        self.backends = tuple("constant" if s is None else s.backend for s in stages)
        # every stage a forest over every label: both stages binary forests (no Python between the
        # stages), or a flat forest that saw all three classes
        forests = (
            (self.kind == "layered" and self.backends == ("kernel", "kernel") and len(self.classes1) == len(self.classes2) == 2)
            or (self.kind == "flat" and self.backends == ("kernel",) and len(self.classes) == 3)
        )
        #: decide_labels is one kernel call: the forests' labels (a flat forest's argmax is the label)
        self._fused = not self._post and forests
        #: the same for a tuned model (calibration map and fitted rule, no people): ``(kernels, post)``
        #: for kernel.rule_decide, else None
        self._rule_post = self._fused_rule_args() if forests else None

    def _fused_rule_args(self) -> tuple | None:
        from hirlbench.fit.calibration import STAGED, WEIGHTED

        cal = self.calibrator
        if self.rule is None or self.person_effects is not None or (cal is not None and len(cal.present_) < 2):
            return None
        present, coef, intercept = cal.args if cal is not None else (np.zeros(0, np.int64), np.zeros((0, 0)), np.zeros(0))
        kind, values = self.rule
        stages = (self.stage,) if self.kind == "flat" else (self.stage1, self.stage2)
        return tuple(s.kernel for s in stages), (cal is not None, present, coef, intercept,
                                                 STAGED if kind == "staged" else WEIGHTED,
                                                 np.ascontiguousarray(values, dtype=np.float64))

    def __getstate__(self) -> dict[str, Any]:
        """What a worker gets: an exact model leaves its fitted reference behind (only the guard of an
        ONNX stage reads it), which is most of its size (89 of 116 MB for the default layered_rf)."""
        state = self.__dict__.copy()
        if self.exact:
            state["reference"] = None
        return state

    def _p1(self, X: np.ndarray) -> np.ndarray:
        return _spread(self.stage1(X) if self.stage1 else None, self.classes1, X.shape[0], 2)[:, 1]

    def _p2(self, X: np.ndarray) -> np.ndarray:
        return _spread(self.stage2(X) if self.stage2 else None, self.classes2, X.shape[0], 2)[:, 1]

    def population_proba(self, X: np.ndarray) -> np.ndarray:
        """The three probabilities before a personalised model's mixture over people (calibrated where
        the model is)."""
        X = np.asarray(X, dtype=np.float64)
        n = X.shape[0]
        if self.kind == "flat":
            P = _spread(self.stage(X) if self.stage else None, self.classes, n, 3)
        else:
            p1, p2 = self._p1(X), self._p2(X)
            P = np.column_stack([1.0 - p1, p1 * p2, p1 * (1.0 - p2)])
        return P if self.calibrator is None else self.calibrator.transform(P)

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        P = self.population_proba(X)
        if self.person_effects is None:
            return P
        from hirlbench.fit.calibration import person_mixture

        return person_mixture(P, self.person_effects)

    __call__ = predict_proba

    def predict_labels(self, proba: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Labels of rows ``X`` (with compiled probabilities ``proba``), by the fitted model's rule."""
        proba = np.atleast_2d(proba)
        if self.rule is not None:
            return self.rule_labels(proba, X)
        if self.exact:
            if self.staged:  # the fitted model's own comparisons, on its own (exact) stage outputs
                X = np.atleast_2d(np.asarray(X, dtype=np.float64))
                return self._staged(self._p1(X), X)
            return np.argmax(proba, axis=1)
        if self.staged:
            p1 = 1.0 - proba[:, 0]
            labels = np.where(p1 >= 0.5, np.where(proba[:, 1] >= proba[:, 2], 1, 2), 0)
            # p2 >= 0.5 <=> p_demo >= p_feedback; guard both boundaries
            near = (np.abs(p1 - 0.5) < GUARD) | ((p1 >= 0.5 - GUARD) & (np.abs(proba[:, 1] - proba[:, 2]) < GUARD))
        else:
            labels = np.argmax(proba, axis=1)
            top2 = np.sort(proba, axis=1)[:, -2:]
            near = (top2[:, 1] - top2[:, 0]) < GUARD
        if near.any():
            self.guarded_rows += int(near.sum())
            labels[near] = self.reference.predict(np.atleast_2d(X)[near])
        return labels

    def rule_labels(self, proba: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Labels of a tuned model's rule on (calibrated) probabilities; with an ONNX stage, rows within
        ``GUARD`` of one of the rule's boundaries are decided by the fitted model."""
        from hirlbench.fit.calibration import staged_labels, weighted_labels

        kind, values = self.rule
        proba = np.atleast_2d(proba)
        if kind == "staged":
            labels = staged_labels(proba, values)
            near = (np.abs(1.0 - proba[:, 0] - values[0]) < GUARD) | (
                np.abs(proba[:, 1] - values[1] * (proba[:, 1] + proba[:, 2])) < GUARD)
        else:
            labels = weighted_labels(proba, values)
            top2 = np.sort(proba * np.asarray(values), axis=1)[:, -2:]
            near = (top2[:, 1] - top2[:, 0]) < GUARD
        if not self.exact and near.any():
            self.guarded_rows += int(near.sum())
            labels[near] = self.reference.predict(np.atleast_2d(X)[near])
        return labels

    def _staged(self, p1: np.ndarray, X: np.ndarray) -> np.ndarray:
        """The staged rule (intervene iff p1 >= 0.5, then demonstration iff p2 >= 0.5), stage 2 only where needed."""
        labels = np.zeros(len(p1), dtype=np.int64)
        need = p1 >= 0.5
        if need.any():
            labels[need] = np.where(self._p2(X[need]) >= 0.5, 1, 2)
        return labels

    def decide_labels(self, X: np.ndarray) -> np.ndarray:
        """``predict_labels(predict_proba(X), X)`` without stage 2 where stage 1 already decides.

        Where "none" wins whatever stage 2 says (exact: ``1 - p1 >= p1``, since ``p1 * p2`` and
        ``p1 * (1 - p2)`` never exceed ``p1``; with an ONNX stage: ``p1 < 0.5 - GUARD``), a
        layered model's second stage does not run (most rows, since people mostly do nothing).
        Same labels, less work.
        """
        X = np.asarray(X, dtype=np.float64)
        if self._post:  # calibrated probabilities, then the fitted rule (no early stop: every tree counts)
            if self._rule_post is not None:
                from hirlbench.fit.kernel import rule_decide

                kernels, post = self._rule_post
                return rule_decide(kernels, X, post)
            return self.predict_labels(self.predict_proba(X), X)
        if self.kind == "flat":
            if self._fused:  # the kernel's argmax, each row's walk stopping once it is certain
                return self.stage.kernel.decide(X)
            return self.predict_labels(self.predict_proba(X), X)
        if self._fused:
            from hirlbench.fit.kernel import layered_decide

            return layered_decide(self.stage1.kernel, self.stage2.kernel, X, self.staged)
        p1 = self._p1(X)
        if self.exact and self.staged:
            return self._staged(p1, X)
        need = ~(1.0 - p1 >= p1) if self.exact else p1 >= 0.5 - GUARD
        labels = np.zeros(len(p1), dtype=np.int64)
        if need.any():
            Xn = X[need]
            p2 = self._p2(Xn)
            q1 = p1[need]
            labels[need] = self.predict_labels(np.column_stack([1.0 - q1, q1 * p2, q1 * (1.0 - p2)]), Xn)
        return labels

    def predict_label(self, proba: np.ndarray, x: np.ndarray) -> int:
        """The label of one row ``x`` (shape (1, n_features))."""
        return int(self.predict_labels(proba, x)[0])


class FittedPredictor:
    """The fitted model itself behind the predictor interface (``run --no-compile``: the slow reference)."""

    def __init__(self, model: Any):
        self.reference = model
        self.content = getattr(model, "content", "model")  #: what its feedback valence comes from, as CompiledModel
        self.features = getattr(model, "features", "paper")  #: the feature set the model reads
        self.demo_content = getattr(model, "demo_content", "lookup")  #: what its demonstrations are

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        return self.reference.predict_proba(X)

    def predict_labels(self, proba: np.ndarray, X: np.ndarray) -> np.ndarray:
        return np.asarray(self.reference.predict(np.atleast_2d(X)))

    def predict_label(self, proba: np.ndarray, x: np.ndarray) -> int:
        return int(self.reference.predict(x)[0])


def compile_model(model: Any, X_check: np.ndarray | None = None) -> CompiledModel:
    """Compile ``model``; when ``X_check`` is given, prove it equal to the fitted model there."""
    compiled = CompiledModel(model)
    if X_check is not None and len(X_check):
        check_equal(model, compiled, X_check)
    return compiled


def check_equal(model: Any, compiled: CompiledModel, X: np.ndarray) -> dict[str, float]:
    """Max probability difference and label agreement; raises CompileError beyond tolerance.

    An exact model (every stage in the forest kernel) must match with difference 0 and its
    ``decide_labels`` must give the fitted model's labels too; with an ONNX stage the tolerance
    is ``TOLERANCE``.
    """
    ref = model.predict_proba(X)
    got = compiled.predict_proba(X)
    diff = float(np.max(np.abs(ref - got))) if len(X) else 0.0
    labels_ref = model.predict(X)
    labels_got = compiled.predict_labels(got, X)
    agree = float(np.mean(labels_ref == labels_got))
    if compiled.exact and agree == 1.0:
        agree = float(np.mean(labels_ref == compiled.decide_labels(X)))
    if diff > (0.0 if compiled.exact else TOLERANCE) or agree < 1.0:
        raise CompileError(
            f"compiled {type(model).__name__} differs from the fitted model: max |dp| = {diff:.2e}, "
            f"label agreement {agree:.4%} on {len(X)} rows"
        )
    return {"max_abs_diff": diff, "label_agreement": agree, "rows": int(len(X)), "exact": compiled.exact}
