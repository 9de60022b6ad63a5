"""The command line: exit codes and one-line errors (real subprocesses where it matters)."""

from __future__ import annotations

from pathlib import Path

from cli_helpers import spjctl
from typer.testing import CliRunner

from spjctl.cli import app

runner = CliRunner()
ROOT = Path(__file__).parent.parent



def test_invalid_config_value_names_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("controller:\n  gain:\n    lam0: fast\n")
    r = spjctl("run", str(bad), "--no-record")
    assert r.returncode == 2
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert str(bad) in lines[0] and "controller.gain.lam0" in lines[0]


def test_unknown_field_and_bad_set_value(tmp_path: Path) -> None:
    bad = tmp_path / "typo.yaml"
    bad.write_text("controller:\n  lawz: esm\n")
    r = runner.invoke(app, ["config", "show", str(bad)])
    assert r.exit_code == 2 and "controller.lawz" in r.output and "unknown field" in r.output
    r = runner.invoke(app, ["config", "show", "--set", "scenario.roll_deg=abc"])
    assert r.exit_code == 2 and "scenario.roll_deg" in r.output


def test_missing_config_file() -> None:
    r = runner.invoke(app, ["config", "show", "nope.yaml"])
    assert r.exit_code == 2 and "nope.yaml" in r.output


def test_unknown_driver_lists_known_ones() -> None:
    r = spjctl("run", "--driver", "ur5-sim", "--no-record")
    assert r.returncode == 2
    assert "ur5-sim" in r.stderr and "viper850-sim" in r.stderr


def test_config_show_prints_resolved_defaults() -> None:
    r = runner.invoke(app, ["config", "show", "--set", "scenario.roll_deg=165"])
    assert r.exit_code == 0
    assert "roll_deg: 165.0" in r.output and "law: spjasm" in r.output


def test_drivers_lists_viper() -> None:
    r = runner.invoke(app, ["drivers"])
    assert r.exit_code == 0 and "viper850-sim" in r.output


def test_run_converges_and_failure_exits_nonzero(tmp_path: Path) -> None:
    r = spjctl("run", "--log", str(tmp_path / "ok.mcap"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "converged" in r.stdout and (tmp_path / "ok.mcap").exists()
    r = spjctl("run", "--no-record", "--set", "loop.max_iterations=10", cwd=tmp_path)
    assert r.returncode == 1 and "budget" in r.stderr
