"""CLI conventions: choices shown in --help, one command table, --json on every reporting command,
side entry points folded into commands (issue 13)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hirlbench.cli import COMMANDS, app

ROOT = Path(__file__).resolve().parents[1]
runner = CliRunner()


def _help(*args: str) -> str:
    res = runner.invoke(app, [*args, "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    return " ".join(res.output.replace("│", " ").split())


def test_run_help_shows_the_allowed_values_of_every_choice_option():
    """Fixed choices list their values; those plugins define say where they are listed (--help loads no plugin)."""
    text = _help("run")
    for shown in ("<argmax|sample>[,...]", "<loky|dask>", "<decision|all>", "<auto|process|none>",
                  "--backend BACKEND", "Values: `hirlbench list tasks --json`", "`hirlbench list tasks`"):
        assert shown in text, shown


@pytest.mark.parametrize("args, shown", [
    (("evaluate",), "paper|grouped|decision|all"),
    (("tune",), "paper|grouped|decision"),
    (("tune",), "--objective OBJECTIVE"),
    (("dataset", "generate"), "--backend BACKEND"),
    (("list",), "teachers|learners|tasks|metrics|datasets"),
])
def test_other_commands_show_their_choices(args, shown):
    assert shown in _help(*args)


@pytest.mark.parametrize("args, option, values", [
    (["run", "--teacher", "none", "--backend", "bullet"], "--backend", "'pybullet', 'kinematic'"),
    (["dataset", "generate", "--out", "x", "--backend", "bullet"], "--backend", "'pybullet', 'kinematic'"),
    (["tune", "--teacher", "flat_rf", "--objective", "f1"], "--objective", "'realism'"),
])
def test_a_plugin_defined_choice_is_still_refused_by_the_parser_naming_the_option_and_values(args, option, values, tmp_path):
    res = subprocess.run([sys.executable, "-m", "hirlbench.cli", *args], capture_output=True, text=True, timeout=300,
                         cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert f"Invalid value for '{option}'" in lines[0] and "is not one of" in lines[0] and values in lines[0]
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_help_never_imports_a_plugin(tmp_path):
    """A plugin whose import is slow or fails cannot delay or break --help: no --help imports it
    (its import would write the marker file); a command that uses the registry does (the control)."""
    site = tmp_path / "site"
    (site / "marker_plugin-1.0.dist-info").mkdir(parents=True)
    marker = tmp_path / "imported"
    (site / "marker_plugin.py").write_text(
        f"import pathlib\npathlib.Path({str(marker)!r}).write_text('imported')\n"
        "raise RuntimeError('this plugin cannot be imported')\n")
    (site / "marker_plugin-1.0.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: marker-plugin\nVersion: 1.0\n")
    (site / "marker_plugin-1.0.dist-info" / "entry_points.txt").write_text("[hirlbench]\nmarker_plugin = marker_plugin\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "hirlbench.cli", *args], capture_output=True, text=True,
                              timeout=300, env=env)

    for args in (["--help"], ["run", "--help"], ["list", "--help"], ["tune", "--help"], ["dataset", "generate", "--help"],
                 ["teach", "--help"], ["check", "--help"]):
        res = cli(*args)
        assert res.returncode == 0, (args, res.stderr)
        assert not marker.exists(), f"hirlbench {' '.join(args)} imported the plugin"
    res = cli("plugins", "--json")
    assert marker.exists() and "this plugin cannot be imported" in res.stdout + res.stderr


def test_the_written_out_choices_agree_with_the_code_that_uses_them():
    from hirlbench.cli import choices as cli_choices
    from hirlbench.fit import evaluate
    from hirlbench.fit import tune
    assert cli_choices.PROTOCOLS == evaluate.PROTOCOLS
    from hirlbench.data.features import FEATURE_SETS
    assert cli_choices.FEATURE_SET_NAMES == tuple(FEATURE_SETS)
    assert cli_choices.objective_names() == list(tune.objectives())


def test_building_the_command_line_does_not_import_pandas():
    code = "import sys, hirlbench.cli; print('pandas' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "False", out.stderr


def test_a_value_outside_the_choices_is_refused_with_the_allowed_values():
    res = runner.invoke(app, ["run", "--teacher", "none", "--executor", "ray"])
    assert res.exit_code == 2
    assert "'ray' is not one of 'loky', 'dask'" in " ".join(res.output.replace("│", " ").split())


def test_every_command_module_is_named_after_its_command():
    """One registration style: the COMMANDS table; each function lives in cli/<command or group>.py."""
    for group, name, fn in COMMANDS:
        assert fn.__module__ == f"hirlbench.cli.{group or name}", (group, name, fn.__module__)
    registered = {c.name for c in app.registered_commands} | {g.name for g in app.registered_groups}
    assert registered == {group or name for group, name, _ in COMMANDS}


def test_no_module_keeps_a_side_entry_point():
    """What `python -m` used to run is a command now (`hirlbench bench --throughput/--scaling`, `hirlbench tasks check`)."""
    offenders = [str(p.relative_to(ROOT)) for base in ("hirlbench", "plugins/hirlbench_panda", "plugins/hirlbench_teachers")
                 for p in (ROOT / base).rglob("*.py")
                 if 'if __name__ == "__main__"' in p.read_text() and p.name not in ("cli.py", "__main__.py")]
    assert offenders == []


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hirlbench.cli", *args], capture_output=True, text=True, timeout=600, cwd=cwd)


def test_dataset_validate_json(tmp_path):
    out = _cli("dataset", "validate", "hirl-synth-v2", "--json")
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert summary["valid"] is True and summary["participants"] == 30 and summary["sessions"] == 90


def test_dataset_generate_json(tmp_path):
    out = _cli("dataset", "generate", "--out", str(tmp_path / "d"), "--participants", "1", "--tasks", "reach",
               "--backend", "kinematic", "--json")
    assert out.returncode == 0, out.stderr
    card = json.loads(out.stdout)
    assert card["summary"]["participants"] == 1 and (tmp_path / "d" / card["file"]).exists()


def test_run_and_leaderboard_json(tmp_path):
    run = _cli("run", "--teacher", "oracle", "--tasks", "reach", "--sessions", "2", "--backend", "kinematic",
               "--out", str(tmp_path / "r"), "--json")
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)  # stdout is the JSON object alone: no tables
    assert summary["sessions_run"] == 2 and summary["failures"] == []
    rows = summary["leaderboard"]["rows"]
    assert any(r.get("teacher") == "oracle" for r in rows)
    assert Path(summary["leaderboard"]["files"]["md"]).exists()
    lb = _cli("leaderboard", str(tmp_path / "r"), "--out", str(tmp_path / "lb"), "--json")
    assert lb.returncode == 0, lb.stderr
    assert json.loads(lb.stdout)["rows"] == rows


def test_tasks_check_reports_every_check_as_a_row():
    out = _cli("tasks", "check", "reach", "--moves", "60", "--json")
    assert out.returncode == 0, out.stderr
    rows = json.loads(out.stdout)
    assert len(rows) == 3 and all(r["task"] == "reach" and r["ok"] is True for r in rows)
    assert {"fidelity", "backends_differ"} <= set(rows[0])


def test_tasks_check_fails_with_exit_1_when_a_check_fails(monkeypatch):
    from hirlbench.cli import tasks as cli_tasks
    class Spec:
        name, plugin = "broken", "test"

        @staticmethod
        def check(name, moves, seed):
            return [{"check": "batch equals single", "ok": False, "differences": 3}]

    class Reg:
        def items(self, kind):
            return [Spec]

    monkeypatch.setattr(cli_tasks, "registry", lambda: Reg())
    res = runner.invoke(app, ["tasks", "check", "--json"])
    assert res.exit_code == 1
    assert "broken: batch equals single" in res.output


def test_bench_throughput_json():
    out = _cli("bench", "--throughput", "--task", "reach", "--teacher", "oracle", "--sessions", "20",
               "--vectorised-only", "--json")
    assert out.returncode == 0, out.stderr
    (row,) = json.loads(out.stdout)
    assert row["measure"] == "throughput" and row["teacher"] == "oracle" and row["vectorised"]["sessions"] == 20
