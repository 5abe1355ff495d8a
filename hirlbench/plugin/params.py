"""Parameters of teachers checked against what they declare, before anything is fitted or written.

:func:`check_params` is the one check of user-given parameters (``--params``, tune results,
``evaluate``, ``run``): names must be declared (the spec's ``params`` or the factory's keyword
arguments), values must be finite and of the declared default's type (an ``int`` default takes
an int, a ``float`` default a number, a ``bool`` default a bool, a ``str`` default a str; a
``None`` default anything). :func:`check_built` then asks a learned teacher's estimators
(scikit-learn's own ``_validate_params``: ranges such as ``n_estimators >= 1``) and
:func:`blame_params` re-raises a third-party parameter error caught around building or fitting
as a :class:`~hirlbench.errors.ParamsError` naming the teacher and the parameter.
"""

from __future__ import annotations

import contextlib
import inspect
import json
import math
import re
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

from hirlbench.errors import ParamsError


def _signature_defaults(factory: Any) -> tuple[dict[str, Any], bool]:
    """(keyword defaults of ``factory``, whether it takes ``**kwargs``); ({}, True) if unknown."""
    try:
        sig = inspect.signature(factory)
    except (TypeError, ValueError):
        return {}, True
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in sig.parameters.values())
    defaults = {
        n: (p.default if p.default is not inspect.Parameter.empty else None)
        for n, p in sig.parameters.items()
        if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    }
    return defaults, takes_any


def declared_params(spec: Any) -> tuple[dict[str, Any], bool]:
    """(name -> default of every parameter ``spec`` declares, whether it accepts any other name)."""
    from hirlbench.plugin.registry import resolve

    try:
        factory = resolve(spec.factory)
    except Exception:  # an unimportable factory is reported where it is built
        return dict(spec.params), True
    defaults, takes_any = _signature_defaults(factory)
    return {**defaults, **dict(spec.params)}, takes_any


def _kind(what: str, spec: Any) -> str:
    return f"{what} {spec.name!r}"


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, Mapping):
        return all(_finite(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(_finite(v) for v in value)
    return True


def _type_problem(value: Any, default: Any) -> str | None:
    """Why ``value`` does not fit the type of ``default`` (None when it fits)."""
    if default is None or value is None:
        return None
    if isinstance(default, bool):
        return None if isinstance(value, bool) else "must be true or false"
    if isinstance(default, int):
        return None if isinstance(value, int) and not isinstance(value, bool) else "must be an integer"
    if isinstance(default, float):
        return None if isinstance(value, (int, float)) and not isinstance(value, bool) else "must be a number"
    if isinstance(default, str):
        return None if isinstance(value, str) else "must be a string"
    return None


def check_params(spec: Any, params: Mapping[str, Any] | None, what: str = "teacher") -> dict[str, Any]:
    """``params`` if every entry is declared by ``spec``, finite and of its default's type, else a ParamsError."""
    if params is None:
        return {}
    if not isinstance(params, Mapping):
        raise ParamsError(f"parameters of {_kind(what, spec)} must be a JSON object of name: value, got {type(params).__name__}")
    declared, takes_any = declared_params(spec)
    for name, value in params.items():
        if not isinstance(name, str):
            raise ParamsError(f"{_kind(what, spec)}: parameter names must be strings, got {name!r}")
        if name not in declared and not takes_any:
            known = ", ".join(k for k in declared if k != "random_state") or "none"
            raise ParamsError(f"{_kind(what, spec)} has no parameter {name!r}; its parameters are: {known}")
        if not _finite(value):
            raise ParamsError(f"{_kind(what, spec)}: parameter {name!r} must be finite, got {value!r}")
        problem = _type_problem(value, declared.get(name))
        if problem:
            raise ParamsError(
                f"{_kind(what, spec)}: parameter {name!r} {problem} (like its default {declared[name]!r}), got {value!r}"
            )
    check_ranges(spec, params, what)
    return dict(params)


def _estimators(obj: Any, seen: set[int], depth: int = 0) -> Iterator[Any]:
    """``obj`` and the estimators nested in its attributes, lists, tuples and dicts."""
    if id(obj) in seen or depth > 6:
        return
    seen.add(id(obj))
    if isinstance(obj, (list, tuple)):
        for v in obj:
            yield from _estimators(v, seen, depth + 1)
        return
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _estimators(v, seen, depth + 1)
        return
    if hasattr(obj, "get_params") and hasattr(obj, "__dict__"):
        yield obj
        for v in vars(obj).values():
            yield from _estimators(v, seen, depth + 1)


def check_built(spec: Any, model: Any, params: Mapping[str, Any]) -> None:
    """Ask every scikit-learn estimator inside ``model`` to validate its parameters (no fit)."""
    with blame_params(spec, params):
        for est in _estimators(model, set()):
            validate = getattr(est, "_validate_params", None)
            if callable(validate) and getattr(type(est), "_parameter_constraints", None) is not None:
                validate()


_SKLEARN_PARAM = re.compile(r"The '([^']+)' parameter of (\w+)")
_GOT = re.compile(r"Got (.+?) instead")


def _culprit(exc: BaseException, params: Mapping[str, Any]) -> str | None:
    """The user parameter an error message is about, if it can be told."""
    text = str(exc)
    m = _SKLEARN_PARAM.search(text)
    if m and m.group(1) in params:
        return m.group(1)
    got = _GOT.search(text)
    if got:
        for name, value in params.items():
            if repr(value) == got.group(1) or str(value) == got.group(1):
                return name
    for name in params:
        if re.search(rf"\b{re.escape(name)}\b", text):
            return name
    return m.group(1) if m else None


@contextlib.contextmanager
def blame_params(spec: Any, params: Mapping[str, Any], what: str = "teacher") -> Iterator[None]:
    """Re-raise a parameter error of third-party code (building, validating, fitting) as a ParamsError."""
    try:
        yield
    except ParamsError:
        raise
    except (ValueError, TypeError) as exc:
        name = _culprit(exc, params)
        is_param_error = type(exc).__name__ == "InvalidParameterError" or name is not None
        if not is_param_error:
            raise
        message = " ".join(str(exc).split()).rstrip(".")
        shown = f"parameter {name!r}" if name else "a parameter"
        value = f" = {params[name]!r}" if name in params else ""
        raise ParamsError(f"{_kind(what, spec)}: {shown}{value} is not valid: {message}") from exc


# -- parameter files ---------------------------------------------------------------------------


def read_params_file(path: str | Path) -> tuple[str | None, dict[str, Any]]:
    """(teacher or None, params) from a params file: ``hirlbench tune``'s format
    (``{"teacher": NAME, "params": {...}}``) or a plain JSON mapping of parameters."""
    from hirlbench.safejson import read_json_file

    path = Path(path)
    data = read_json_file(path, "params file", ParamsError)  # no FIFO, no 100,000-deep nesting, no 5,000-digit int
    if not isinstance(data, dict):
        raise ParamsError(f"params file {str(path)!r} must hold a JSON object, not a {type(data).__name__}")
    if "params" in data and "teacher" in data:
        if not isinstance(data["params"], dict) or not isinstance(data["teacher"], str):
            raise ParamsError(f"params file {str(path)!r}: 'teacher' must be a name and 'params' an object")
        return data["teacher"], dict(data["params"])
    return None, data


def params_by_teacher(files: Iterable[str | Path], teachers: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Teacher -> parameters from ``--params`` files, in order (a later file's value wins): a
    ``hirlbench tune`` result applies to the teacher it names (which must be one of
    ``teachers``), a mapping of teacher names to objects (``{"huang": {...}, "oracle": {...}}``,
    every key one of ``teachers``) to each of them, a plain mapping to every one of ``teachers``.
    Teachers no file names get ``{}``."""
    out: dict[str, dict[str, Any]] = {name: {} for name in teachers}
    for path in files:
        owner, params = read_params_file(path)
        if owner is None and params and all(k in out and isinstance(v, dict) for k, v in params.items()):
            for name, own in params.items():
                out[name].update(own)
            continue
        if owner is not None and owner not in out:
            raise ParamsError(f"params file {str(path)!r} is for teacher {owner!r}, which is not among "
                              f"--teacher {', '.join(teachers)}")
        for name in [owner] if owner else teachers:
            out[name].update(params)
    return out


def _type_name(default: Any) -> str:
    """The declared type of a parameter, from its default (what ``--param`` values are parsed as)."""
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    if isinstance(default, float):
        return "float"
    if isinstance(default, str):
        return "str"
    return "any"  # a None default (or a structure): a JSON value


def param_table(spec: Any) -> dict[str, dict[str, Any]]:
    """Every declared parameter of a teacher or learner: ``{name: {"type", "default", "range"}}``.

    ``type`` comes from the default (bool, int, float, str; ``any`` for a None default, read as
    JSON); ``range`` is the spec's ``param_ranges`` entry ``[low, high]`` (inclusive, None: open)
    or None when it declares none. ``rng`` and ``random_state`` are the engine's, not parameters.
    """
    declared, _ = declared_params(spec)
    ranges = dict(getattr(spec, "param_ranges", {}) or {})
    return {
        name: {"type": _type_name(default), "default": default,
               "range": list(ranges[name]) if name in ranges else None}
        for name, default in declared.items() if name not in ("rng", "random_state")
    }


def _parse_value(text: str, kind: str) -> Any:
    """``text`` as a value of declared type ``kind``; ValueError when it is not one."""

    if kind == "bool":
        low = text.strip().lower()
        if low in ("true", "1", "yes"):
            return True
        if low in ("false", "0", "no"):
            return False
        raise ValueError("must be true or false")
    if kind == "int":
        try:
            return int(text)
        except ValueError:
            raise ValueError("must be an integer") from None
    if kind == "float":
        try:
            return float(text)
        except ValueError:
            raise ValueError("must be a number") from None
    if kind == "str":
        return text
    try:
        return json.loads(text)
    except ValueError:
        return text


def check_ranges(spec: Any, params: Mapping[str, Any], what: str = "teacher") -> None:
    """Refuse a numeric parameter outside the spec's declared ``param_ranges`` in one sentence."""
    for name, (low, high) in dict(getattr(spec, "param_ranges", {}) or {}).items():
        value = params.get(name)
        if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if (low is not None and value < low) or (high is not None and value > high):
            shown = f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
            raise ParamsError(f"{_kind(what, spec)}: parameter {name!r} must lie in {shown}, got {value!r}")


def parse_assignments(values: Iterable[str], specs: Mapping[str, Any], option: str,
                      what: str = "teacher") -> dict[str, dict[str, Any]]:
    """``--param NAME.PARAM=VALUE`` options as ``{NAME: {PARAM: value}}``, each value parsed by its declared type.

    ``specs`` maps the names this run uses to their specs. Refused in one sentence naming the
    option: no ``.``/``=``, a name not in the run, a parameter it does not declare, a value not
    of its type or outside its range, the same parameter given twice.
    """
    out: dict[str, dict[str, Any]] = {}
    for raw in values:
        head, eq, text = raw.partition("=")
        name, dot, param = head.partition(".")
        if not eq or not dot or not name or not param:
            raise ParamsError(f"{option} {raw!r} must look like {what.upper()}.NAME=VALUE (e.g. huang.delay=2)")
        if name not in specs:
            raise ParamsError(f"{option} {raw!r} names {what} {name!r}, which is not in this run "
                              f"({', '.join(specs) or 'none'})")
        spec = specs[name]
        table = param_table(spec)
        _, takes_any = declared_params(spec)
        if param not in table and not takes_any:
            raise ParamsError(f"{option} {raw!r}: {_kind(what, spec)} has no parameter {param!r}; "
                              f"its parameters are: {', '.join(table) or 'none'}")
        if param in out.get(name, {}):
            raise ParamsError(f"{option} sets {name}.{param} twice ({out[name][param]!r} and {text!r}); give it once")
        kind = table.get(param, {"type": "any"})["type"]
        try:
            value = _parse_value(text, kind)
        except ValueError as exc:
            raise ParamsError(f"{option} {raw!r}: parameter {param!r} of {_kind(what, spec)} {exc} "
                              f"(like its default {table[param]['default']!r})") from None
        out.setdefault(name, {})[param] = value
    for name, params in out.items():
        check_params(specs[name], params, what)
    return out
