"""CLI conventions (issue 11.6): --version, exit codes in --help, config schema, --json."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from spjctl import __version__
from spjctl.cli import app
from spjctl.config import RunConfig, load_config, validate

runner = CliRunner()


def test_version() -> None:
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.stdout == f"spjctl {__version__}\n"


def test_exit_codes_are_in_the_help() -> None:
    r = runner.invoke(app, ["--help"])
    text = " ".join(r.stdout.split())
    assert r.exit_code == 0 and "Exit codes: 0 success" in text and "2 bad input" in text and "130 interrupted" in text


def test_config_schema_is_the_json_schema_of_a_run_config() -> None:
    r = runner.invoke(app, ["config", "schema"])
    assert r.exit_code == 0
    schema = json.loads(r.stdout)
    assert schema == json.loads(json.dumps(RunConfig.model_json_schema()))
    assert {"loop", "controller", "record", "robot"} <= set(schema["properties"])
    assert validate({}, "defaults").loop.dt == schema["$defs"]["LoopConfig"]["properties"]["dt"]["default"]


def test_run_and_info_json(tmp_path: Path) -> None:
    log = tmp_path / "j.mcap"
    r = runner.invoke(app, ["run", "--json", "--log", str(log)])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)  # one object, nothing else on stdout
    assert doc["reason"] == "converged" and doc["metrics"]["iterations"] > 100 and doc["log"] == str(log)
    r = runner.invoke(app, ["info", "--json", str(log)])
    assert r.exit_code == 0, r.output
    info = json.loads(r.stdout)
    n = doc["metrics"]["iterations"]
    assert info["complete"] and info["topics"]["/spjctl/observation"] == n and info["schema_version"] == 2
    assert info["outcome"]["metrics"] == doc["metrics"] and info["problems"] == []


def test_golden_on_the_users_own_logs(tmp_path: Path) -> None:
    """`spjctl golden DIR|LOG...` (issue 11.7): any logs replay open loop from their observations."""
    from spjctl.episode import run_episode

    d = tmp_path / "lab"
    for name, sets in (("a.mcap", []), ("sub/b.mcap", ["controller.gain.lam0=4.0"]),
                       ("kortex.mcap", ["driver=kortex-fake", "loop.max_iterations=30"])):
        cfg = load_config(None, sets) if sets else load_config(None)
        run_episode(cfg, d / name)
    r = runner.invoke(app, ["golden", str(d)])
    assert r.exit_code == 0, r.output
    assert "a.mcap" in r.stdout and "kortex.mcap" in r.stdout and "ok" in r.stdout
    raw = (d / "a.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(raw[: len(raw) // 2])
    r = runner.invoke(app, ["golden", str(d / "a.mcap"), str(tmp_path / "cut.mcap")])
    assert r.exit_code == 1 and "partial log" in " ".join(r.stdout.split())
    assert runner.invoke(app, ["golden", str(tmp_path / "cut.mcap"), "--allow-partial"]).exit_code == 0
    assert runner.invoke(app, ["golden", str(tmp_path / "none")]).exit_code == 2
    assert runner.invoke(app, ["golden", str(d), "--rerecord"]).exit_code == 2
    assert runner.invoke(app, ["golden", str(d), "--tolerance", "nan"]).exit_code == 2
