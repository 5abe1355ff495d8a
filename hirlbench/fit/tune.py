"""Hyper-parameter tuning of learned teachers with Optuna (``hirlbench tune``).

An objective is a function ``objective(spec, params, dataset, protocol, seed) -> float``
(:func:`objectives`). Every registered predictive metric is one, named after it (macro-F1 for the
built-ins, the default): it scores a candidate by that metric averaged over :data:`INNER_FOLDS`
inner splits of the protocol's *training* rows (participants held out for ``grouped``/``decision``,
stratified rows for ``paper``), so tuning never sees the test rows that ``hirlbench evaluate``
scores with the same seed. ``realism`` scores short deployments with the registered realism score.

Studies live in a storage (a journal file by default, an RDB URL on request) and resume: the
trial count asked for is the **total** of finished trials, so rerunning with the same count does
nothing new and a larger count adds the difference. The best parameters go to
``best-params-<teacher>.json``, which ``hirlbench evaluate --params`` reads.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from hirlbench.data.catalog import Dataset
from hirlbench.fit.evaluate import (
    EvaluationError, check_protocol, feature_matrix, feature_set_of, fit_with_groups, label_codes, resolve_params, split,
)
from hirlbench.plugin.registry import MetricSpec, TeacherSpec, resolve, unknown_message
from hirlbench.run.records import atomic_write_text
from hirlbench.safejson import loads_limited

INNER_FOLDS = 3
DEFAULT_OUT = Path("hirlbench-results") / "tune"
JOURNAL_NAME = "optuna-journal.log"
#: TPE settings, passed explicitly (Optuna 5 changed the defaults) and recorded in every result
TPE_SETTINGS: dict[str, Any] = {
    "n_startup_trials": 10,
    "n_ei_candidates": 24,
    "multivariate": True,
    "constant_liar": True,
}
PARAMS_FILE_FORMAT = 1


class TuneError(EvaluationError):
    """A user-facing problem with a tuning request; one sentence."""


@dataclass(frozen=True)
class Objective:
    """A tuning objective: ``fn(spec, params, dataset, protocol, seed) -> float``."""

    name: str
    fn: Callable[[TeacherSpec, Mapping[str, Any], Dataset, str, int], float]
    direction: str
    description: str


def _inner_seed(seed: int, fold: int) -> int:
    return int(np.random.SeedSequence([seed, fold]).generate_state(1)[0])


def predictive_objective(
    metric: MetricSpec, spec: TeacherSpec, params: Mapping[str, Any], dataset: Dataset, protocol: str, seed: int
) -> float:
    """Mean of the predictive ``metric`` over :data:`INNER_FOLDS` inner splits of the protocol's training rows."""
    frame = dataset.frame
    outer_train, _ = split(frame, protocol, seed)
    inner = frame.iloc[outer_train]
    # decision rows are already filtered: the inner splits hold out participants
    inner_protocol = "paper" if protocol == "paper" else "grouped"
    resolved = resolve_params(spec, params, seed)
    # features of the whole sessions (the history set reads every row before a decision point)
    X, y = feature_matrix(frame, feature_set_of(resolved))[outer_train], label_codes(inner)
    groups = inner["participant_id"].astype(str).to_numpy()
    values = []
    for fold in range(INNER_FOLDS):
        train, test = split(inner, inner_protocol, _inner_seed(seed, fold))
        model = resolve(spec.factory)(**resolved)
        fit_with_groups(model, X[train], y[train], groups[train])
        values.append(metric(y[test], np.asarray(model.predict(X[test])).astype(int)))
    return float(np.mean(values))


def macro_f1_objective(
    spec: TeacherSpec, params: Mapping[str, Any], dataset: Dataset, protocol: str, seed: int
) -> float:
    """:func:`predictive_objective` of the headline predictive metric (macro-F1)."""
    from hirlbench.plugin.manager import get_registry

    return predictive_objective(get_registry().headline("predictive"), spec, params, dataset, protocol, seed)


#: short deployments scored by the realism objective (kinematic backend: the same grid MDP)
REALISM_SESSIONS = 10
REALISM_FOLDS = 5


def realism_objective(
    spec: TeacherSpec, params: Mapping[str, Any], dataset: Dataset, protocol: str, seed: int
) -> float:
    """Realism score of short cross-fitted deployments against participants the models never saw.

    Within the protocol's training participants (the outer test participants are never seen),
    the candidate is cross-fitted as ``hirlbench run`` does it: :data:`REALISM_FOLDS` folds of
    participants, each fold's model fitted on the other folds' decision points and deployed
    (its decision rule, the per-task content of its training participants) in the sessions
    ``i`` with ``i % folds == k``, ``REALISM_SESSIONS`` sessions per task (every registered task)
    on its fastest backend; the pooled sessions are compared with every inner participant's
    sessions by the registered realism score (the rank-1 realism metric); the objective is the
    mean over tasks.
    """
    from hirlbench.run.keys import session_seed
    from hirlbench.fit.compile import compile_model
    from hirlbench.fit.deploy import DeployedTeacher, content_policies
    from hirlbench.fit.evaluate import fit_and_score, grouped_participants
    from hirlbench.plugin.manager import get_registry
    from hirlbench.run.records import human_sessions, session_trace
    from hirlbench.sim.session import run_session

    reg = get_registry()
    frame = dataset.frame
    outer_train, _ = grouped_participants(frame, seed)
    inner = frame[frame["participant_id"].isin(outer_train)].reset_index(drop=True)
    inner_data = Dataset(name=dataset.name, path=dataset.path, sha256=dataset.sha256, frame=inner)
    folds = min(REALISM_FOLDS, inner["participant_id"].nunique())
    record, models, *_ = fit_and_score(spec, inner_data, "decision", _inner_seed(seed, 0), params=dict(params) or None,
                                   folds=folds)
    who = inner["participant_id"].astype(str)
    deployed = [
        (compile_model(model), content_policies(inner[~who.isin(held)]))
        for model, held in zip(models, record["fold_participants"])
    ]
    from hirlbench.data.events import event_table
    from hirlbench.data.judge import optimal_moves

    score = reg.headline("realism")
    fold_of = {p: k for k, held in enumerate(record["fold_participants"]) for p in held}
    values = []
    for task in reg.default_tasks():
        spec_ = reg.task(task)
        env = spec_.make(backend=spec_.fastest_backend)
        optimal = optimal_moves(reg, [task]).get(task)
        sims = []
        for i in range(REALISM_SESSIONS):
            predictor, policies = deployed[i % folds]
            teacher = DeployedTeacher(predictor, policies[task])
            res = run_session(env, teacher, seed=session_seed(seed, task, i), task_name=task)
            sims.append({"metrics": res.outcome, "trace": session_trace(res.rows), "fold": i % folds,
                         "events": _events(event_table(res.rows, optimal))})
        rows = inner[inner["task"] == task]
        humans = human_sessions(rows)
        events = event_table(rows, optimal)
        for h in humans:  # the conditional realism reads each session's events and fold
            h["fold"] = fold_of.get(h["participant_id"], -1)
            h["events"] = _events(events[events["session_id"] == h["session_id"]])
        value = score(sims, humans)
        if np.isfinite(value):
            values.append(value)
    return float(np.mean(values)) if values else float("nan")


def _events(table: Any) -> list[list[float]]:
    """An :func:`~hirlbench.data.events.event_table`'s feature rows of one session."""
    from hirlbench.data.events import EVENT_FEATURES

    return table[list(EVENT_FEATURES)].to_numpy(dtype=float).tolist()


REALISM_OBJECTIVE = "realism"


def _direction(metric: MetricSpec) -> str:
    return "maximize" if metric.higher_is_better else "minimize"


def objectives(registry: Any = None) -> dict[str, Objective]:
    """Every objective by name: one per registered predictive metric (the headline first), and ``realism``."""
    from functools import partial

    if registry is None:
        from hirlbench.plugin.manager import get_registry

        registry = get_registry()
    predictive = registry.ranking("predictive") + [m for m in registry.metrics_of("predictive") if m.rank is None]
    out = {
        m.name: Objective(m.name, partial(predictive_objective, m), _direction(m),
                          f"mean {m.name} over {INNER_FOLDS} inner splits of the protocol's training rows")
        for m in predictive
    }
    score = registry.headline("realism")
    out[REALISM_OBJECTIVE] = Objective(
        REALISM_OBJECTIVE, realism_objective, _direction(score),
        f"{score.name} of {REALISM_SESSIONS} cross-fitted sessions per task vs the inner participants",
    )
    return out


def default_objective() -> str:
    """The objective ``hirlbench tune`` uses when none is named: the headline predictive metric."""
    from hirlbench.plugin.manager import get_registry

    return get_registry().headline("predictive").name


def get_objective(name: str) -> Objective:
    """The objective called ``name``; a one-sentence :class:`TuneError` otherwise."""
    known = objectives()
    if name in known:
        return known[name]
    raise TuneError(unknown_message("objective", name, known).split(" (see")[0])


def study_name(spec: TeacherSpec, objective: str, protocol: str, seed: int, dataset: Dataset) -> str:
    """One study per teacher version, objective, protocol, seed and dataset content."""
    digest = (dataset.sha256 or "unhashed")[:12]
    return f"{spec.name}-v{spec.version}-{objective}-{protocol}-seed{seed}-{digest}"


def open_storage(storage: str | None, out_dir: Path) -> tuple[Any, str]:
    """(Optuna storage, its description): journal file by default, an RDB URL if given one."""
    import optuna
    from optuna.storages.journal import JournalFileBackend

    check_storage(storage, out_dir)
    if storage and "://" in storage:
        return storage, storage
    path = Path(storage) if storage else out_dir / JOURNAL_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    return optuna.storages.JournalStorage(JournalFileBackend(str(path))), str(path)


def check_storage(storage: str | None, out_dir: Path) -> None:
    """Refuse, before anything is written, a storage that cannot work or is not Optuna's.

    An RDB URL must be one SQLAlchemy understands with its driver installed; a journal file that
    already exists must be an Optuna journal (an unrelated file is never appended to).
    """
    from hirlbench.run.outdir import check_output_folder

    if storage and "://" in storage:
        try:
            import sqlalchemy

            url = sqlalchemy.engine.make_url(storage)
            sqlalchemy.create_engine(storage)  # imports the driver; does not connect
        except ModuleNotFoundError as exc:
            raise TuneError(
                f"--storage {storage!r} needs the database driver {exc.name!r}, which is not installed "
                "(install it, or leave out --storage for a journal file)"
            ) from None
        except Exception as exc:  # sqlalchemy.exc.ArgumentError, NoSuchModuleError ...
            raise TuneError(f"--storage {storage!r} is not a database URL SQLAlchemy can use ({type(exc).__name__}: {exc})") from None
        if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
            # SQLite creates the file, not its folder: a missing folder fails deep inside SQLAlchemy
            check_output_folder(Path(url.database).parent, force=True, what="the --storage database's folder")
            if not Path(url.database).parent.is_dir():
                raise TuneError(f"--storage {storage!r}: the folder {str(Path(url.database).parent)!r} does not exist; "
                                "create it first, or leave out --storage for a journal file")
        return
    if storage is None:
        check_output_folder(out_dir, force=True, what="--out")
        path = out_dir / JOURNAL_NAME
    else:
        path = Path(storage)
        check_output_folder(path.parent if str(path.parent) else Path("."), force=True, what="the --storage folder")
    if path.exists():
        if not path.is_file():
            raise TuneError(f"--storage {str(path)!r} is not a file")
        if path.stat().st_size and not _is_journal(path):
            raise TuneError(
                f"--storage {str(path)!r} is not an Optuna journal (its first line is not a journal entry); "
                "it was left untouched — choose another file"
            )


def _is_journal(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            first = fh.readline(1 << 20)
        entry = loads_limited(first)
    except (OSError, ValueError):
        return False
    return isinstance(entry, dict) and "op_code" in entry


def sampler_settings(seed: int) -> dict[str, Any]:
    """What the best-params file records about the sampler."""
    import optuna

    return {
        "name": "TPESampler",
        "seed": seed,
        **TPE_SETTINGS,
        "reseeded_per_run": "each run seeds TPE with SeedSequence([seed, finished_trials])",
        "optuna_version": optuna.__version__,
    }


def _finished(study: Any) -> list[Any]:
    from optuna.trial import TrialState

    return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))


def tune(
    spec: TeacherSpec,
    dataset: Dataset,
    n_trials: int,
    objective: str | None = None,
    protocol: str = "grouped",
    storage: str | None = None,
    out_dir: str | Path = DEFAULT_OUT,
    seed: int = 0,
    on_trial: Callable[[int, int], None] | None = None,
) -> dict:
    """Run the study up to ``n_trials`` finished trials, write the best params; returns that record.

    on_trial: called ``(finished_trials, n_trials)`` once at the start and after each trial.
    """
    import optuna
    from optuna.study import MaxTrialsCallback

    objective = objective or default_objective()
    obj = get_objective(objective)
    check_protocol(protocol)
    resolve_params(spec, None, seed)  # learned, and its defaults fit the factory
    if spec.search_space is None:
        raise TuneError(f"teacher {spec.name!r} has no search space to tune")
    if n_trials < 1:
        raise TuneError(f"--trials must be at least 1, got {n_trials}")
    search_space = resolve(spec.search_space)
    out_dir = Path(out_dir)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    store, where = open_storage(storage, out_dir)
    name = study_name(spec, objective, protocol, seed, dataset)
    study = optuna.create_study(study_name=name, storage=store, direction=obj.direction, load_if_exists=True)
    before = len(_finished(study))
    # a resumed run must not replay the first run's random draws: seed by the trials done so far
    study.sampler = optuna.samplers.TPESampler(seed=_inner_seed(seed, before), **TPE_SETTINGS)
    for key, value in {
        "teacher": spec.name,
        "teacher_version": spec.version,
        "objective": objective,
        "protocol": protocol,
        "seed": seed,
        "dataset": dataset.name,
        "dataset_sha256": dataset.sha256,
    }.items():
        study.set_user_attr(key, value)

    def run_trial(trial: Any) -> float:
        proposed = search_space(trial)
        trial.set_user_attr("params", proposed)
        try:
            return obj.fn(spec, proposed, dataset, protocol, seed)
        except Exception as exc:
            trial.set_user_attr("error", f"{type(exc).__name__}: {exc}")
            raise

    def report(study: Any, trial: Any) -> None:
        if on_trial is not None:
            on_trial(len(_finished(study)), n_trials)

    report(study, None)
    remaining = n_trials - before
    if remaining > 0:
        study.optimize(
            run_trial,
            n_trials=remaining,
            catch=(ValueError, RuntimeError),
            callbacks=[MaxTrialsCallback(n_trials), report],
        )
    finished = _finished(study)
    if not finished:
        errors = [t.user_attrs.get("error") for t in study.trials if t.user_attrs.get("error")]
        raise TuneError(
            f"no trial of study {name!r} finished" + (f"; the first failure was: {errors[0]}" if errors else "")
        )
    best = study.best_trial
    params = {k: v for k, v in resolve_params(spec, best.user_attrs["params"], seed).items() if k != "random_state"}
    record = {
        "format": PARAMS_FILE_FORMAT,
        "teacher": spec.name,
        "teacher_version": spec.version,
        "objective": objective,
        "direction": obj.direction,
        "protocol": protocol,
        "seed": seed,
        "inner_folds": INNER_FOLDS,
        "best_value": float(best.value),
        "best_trial": best.number,
        "params": params,
        "n_trials": len(finished),
        "n_trials_this_run": len(finished) - before,
        "n_failed": sum(1 for t in study.trials if t.user_attrs.get("error")),
        "study_name": name,
        "storage": where,
        "sampler": sampler_settings(seed),
        "dataset": dataset.name,
        "dataset_sha256": dataset.sha256,
    }
    path = out_dir / f"best-params-{spec.name}.json"
    atomic_write_text(path, json.dumps(record, indent=2) + "\n")
    return {**record, "path": str(path)}
