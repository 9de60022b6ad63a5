"""`spjctl diff A B` and the `spjctl_replay` pytest plugin (issue 11, item 7)."""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
from importlib.metadata import entry_points
from pathlib import Path

import pytest
from typer.testing import CliRunner

from spjctl.cli import app
from spjctl.config import load_config
from spjctl.diff import diff_logs
from spjctl.plot import png_is_blank
from spjctl.record import T_CMD
from tests.cli_helpers import one_line
from tests.log_helpers import rewrite

runner = CliRunner()
SHORT = ["loop.max_iterations=25", "record.image_every=0", "controller.law=spjesm", "controller.gain.kind=constant"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Two short runs differing only in the constant gain λ, and a copy of the first whose
    command at k = 7 was changed by 1e-3 rad/s on joint 0 (rewritten with the official writer)."""
    from spjctl.episode import run_episode

    d = tmp_path_factory.mktemp("diff")
    out = {}
    for name, lam in (("lam05", 0.5), ("lam08", 0.8)):
        out[name] = d / f"{name}.mcap"
        run_episode(load_config(None, [*SHORT, f"controller.gain.lam={lam}"]), out[name])

    def bump(topic: str, msg: dict) -> dict:
        if topic == T_CMD and msg["k"] == 7:
            msg["qdot_cmd"][0] += 1e-3
        return msg

    out["k7"] = d / "k7.mcap"
    rewrite(out["lam05"], out["k7"], bump)
    return out


def test_different_gain_diverges_at_the_first_step_with_metric_deltas(logs: dict[str, Path], tmp_path: Path) -> None:
    rep = diff_logs(logs["lam05"], logs["lam08"])
    # Same start, same features: q̇ = -λ J⁺e differs at once, by a factor 0.8/0.5 (until saturation).
    assert rep.first_divergence == 0 and not rep.identical
    assert rep.delta("max_qdot_cmd") > 0  # a larger gain commands faster joints
    assert rep.delta("final_error_norm") != 0
    png = tmp_path / "d.png"
    r = runner.invoke(app, ["diff", str(logs["lam05"]), str(logs["lam08"]), "-o", str(png)])
    assert r.exit_code == 1, r.output
    assert "first divergence at step k=0" in r.stdout and "max_qdot_cmd" in r.stdout
    assert png.exists() and not png_is_blank(png)


def test_a_log_against_itself_is_identical(logs: dict[str, Path]) -> None:
    rep = diff_logs(logs["lam05"], logs["lam05"])
    assert rep.identical and rep.max_diff == 0.0 and rep.first_divergence is None
    assert all(rep.delta(n) in (0.0, None) for n in rep.metrics)
    r = runner.invoke(app, ["diff", str(logs["lam05"]), str(logs["lam05"])])
    assert r.exit_code == 0, r.output
    assert "identical" in r.stdout


def test_one_changed_command_is_found_at_its_step(logs: dict[str, Path]) -> None:
    rep = diff_logs(logs["lam05"], logs["k7"])
    assert rep.first_divergence == 7
    assert math.isclose(rep.max_diff, 1e-3, rel_tol=1e-9)  # the only change, by hand
    assert rep.steps_a == rep.steps_b == 25
    # Within a tolerance above the change they are the same; just below it they are not.
    assert diff_logs(logs["lam05"], logs["k7"], tolerance=2e-3).identical
    assert diff_logs(logs["lam05"], logs["k7"], tolerance=0.5e-3).first_divergence == 7
    r = runner.invoke(app, ["diff", str(logs["lam05"]), str(logs["k7"])])
    assert r.exit_code == 1 and "k=7" in r.stdout
    assert runner.invoke(app, ["diff", str(logs["lam05"]), str(logs["k7"]), "--tolerance", "0.002"]).exit_code == 0


def test_bad_input_is_one_line_and_exit_2(logs: dict[str, Path], tmp_path: Path) -> None:
    a = str(logs["lam05"])
    raw = logs["lam05"].read_bytes()
    (tmp_path / "cut.mcap").write_bytes(raw[: len(raw) // 2])
    (tmp_path / "text.mcap").write_text("not a log")
    cases = [
        ([a, str(tmp_path / "none.mcap")], "none.mcap: no such log"),
        ([a, str(tmp_path / "cut.mcap")], "cut.mcap"),
        ([str(tmp_path / "text.mcap"), a], "not an MCAP file"),
        ([a, a, "--tolerance", "nan"], "--tolerance"),
        ([a, a, "--tolerance", "inf"], "--tolerance"),
        ([a, a, "--tolerance", "-1e-9"], "--tolerance"),
    ]
    for args, what in cases:
        r = runner.invoke(app, ["diff", *args])
        assert r.exit_code == 2, (args, r.output)
        assert what in one_line(r.stderr), (args, r.stderr)
        assert "Traceback" not in r.output


def test_help_documents_the_exit_codes() -> None:
    r = runner.invoke(app, ["diff", "--help"])
    text = " ".join(r.stdout.split())
    assert "Exit 0" in text and "1: they differ" in text and "2: bad input" in text


# --- the pytest plugin, from a user's own project in tmp_path ------------------------------------


def _user_pytest(project: Path) -> subprocess.CompletedProcess[str]:
    """pytest run in the user's project, as their CI would. The plugin comes from the
    ``pytest11`` entry point when this environment's install has it (a venv installed before
    the entry point existed needs ``-p``: same plugin, loaded by name)."""
    installed = any(ep.value == "spjctl.pytest_plugin" for ep in entry_points(group="pytest11"))
    extra = [] if installed else ["-p", "spjctl.pytest_plugin"]
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *extra, "test_mine.py"],
        capture_output=True, text=True, cwd=project, timeout=240,
    )


def test_pyproject_registers_the_plugin() -> None:
    import tomllib

    meta = tomllib.loads((Path(__file__).parent.parent / "pyproject.toml").read_text())
    assert meta["project"]["entry-points"]["pytest11"] == {"spjctl": "spjctl.pytest_plugin"}


def test_users_ci_replays_their_logs_and_fails_on_a_tampered_one(logs: dict[str, Path], tmp_path: Path) -> None:
    project = tmp_path / "lab"
    (project / "logs" / "mine" / "sub").mkdir(parents=True)
    (project / "logs" / "mine" / "a.mcap").write_bytes(logs["lam05"].read_bytes())
    (project / "logs" / "mine" / "sub" / "b.mcap").write_bytes(logs["lam08"].read_bytes())
    (project / "test_mine.py").write_text(textwrap.dedent("""
        def test_logs(spjctl_replay):
            assert spjctl_replay("logs/mine/") == 2
    """))
    r = _user_pytest(project)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 passed" in r.stdout

    # A command changed after the fact (k = 7, +1e-3 rad/s): the law no longer reproduces it.
    (project / "logs" / "mine" / "sub" / "b.mcap").write_bytes(logs["k7"].read_bytes())
    r = _user_pytest(project)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "1 of 2 log(s) do not replay" in r.stdout
    assert "b.mcap: does not replay: first mismatch at step 7" in r.stdout
    assert "Traceback" not in r.stdout

    # A missing folder is named too.
    (project / "test_mine.py").write_text("def test_logs(spjctl_replay):\n    spjctl_replay('logs/gone/')\n")
    r = _user_pytest(project)
    assert r.returncode == 1 and "logs/gone: no such log or folder" in r.stdout, r.stdout


def test_a_shorter_run_diverges_where_it_stops(logs: dict[str, Path], tmp_path: Path) -> None:
    """The same run with a 20-iteration budget: the same commands for k < 20, none after."""
    from spjctl.episode import run_episode

    short = tmp_path / "short.mcap"
    run_episode(load_config(None, [*SHORT, "controller.gain.lam=0.5", "loop.max_iterations=20"]), short)
    rep = diff_logs(logs["lam05"], short)
    assert (rep.steps_a, rep.steps_b, rep.first_divergence, rep.max_diff) == (25, 20, 20, 0.0)
    assert rep.delta("iterations") == -5 and not rep.identical
