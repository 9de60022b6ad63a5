"""Adversarial inputs (issue 10): every bad value is refused in one line, nothing moves the arm.

Each case asserts the exact exit code, a one-line message naming the file and
field, no traceback; where an arm (the Kortex fake) is involved, exactly one
Stop in the fake's own record and no non-zero command after it. Cases run
in-process (typer's CliRunner, or the loop itself) to keep the suite fast.

Sections (others add theirs below, under their own headers):
  1. config values          (hostile_cases.CONFIG_VALUES)
  2. config files and --set (hostile_cases.CONFIG_FILES)
  3. the CLI edge           (driver rejections, --out, logs for info/replay, resim)
  4. supervisor: feedback   (jumps, NaN/Inf, partial detections)
  5. supervisor: the stop   (no command after Stop; a failed Stop retried)
  6. bounded resources      (rate keeper statistics, reprs)
  7. secrets                (robot.password)
"""

from __future__ import annotations

from pathlib import Path

import pytest
from hostile_cases import CONFIG_FILES, CONFIG_VALUES
from typer.testing import CliRunner

from spjctl.cli import app

runner = CliRunner()


def invoke(*args: str, env: dict[str, str] | None = None) -> tuple[int, str, str]:
    """Run ``spjctl ARGS`` in-process: (exit code, stdout, stderr); an uncaught exception fails."""
    r = runner.invoke(app, list(args), env=env)
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise AssertionError(f"uncaught {type(r.exception).__name__}: {r.exception!r}") from r.exception
    return r.exit_code, r.stdout, r.stderr


def one_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    assert len(lines[0]) < 600, lines[0]  # bounded, whatever the input
    return lines[0]


def set_args(sets: list[str]) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


# == 1. config values ==========================================================================
@pytest.mark.parametrize(
    ("case", "text", "sets", "code", "fragments"), CONFIG_VALUES, ids=[c[0] for c in CONFIG_VALUES]
)
def test_config_value_refused_at_load(
    tmp_path: Path, case: str, text: str | None, sets: list[str], code: int, fragments: list[str]
) -> None:
    args = []
    if text is not None:
        (tmp_path / "c.yaml").write_text(text)
        args.append(str(tmp_path / "c.yaml"))
    rc, out, err = invoke("config", "show", *args, *set_args(sets))
    line = one_line(err)
    assert rc == code, line
    assert out == ""  # nothing resolved, nothing printed
    for f in fragments:
        assert f in line, (f, line)
    if text is not None:
        assert str(tmp_path / "c.yaml") in line


def test_a_refused_value_never_builds_the_driver(tmp_path: Path) -> None:
    """`run` refuses before any driver exists: the Kortex fake's journal is never created."""
    j = tmp_path / "journal.jsonl"
    rc, _, err = invoke(
        "run", "--no-record", "--driver", "kortex-fake", "--set", f"robot.fake.journal={j}",
        "--set", "robot.speed_limit=-0.3",
    )
    assert rc == 2 and "robot.speed_limit" in one_line(err)
    assert not j.exists()


# == 2. config files and --set ==================================================================
@pytest.mark.parametrize(
    ("case", "content", "sets", "code", "fragments"), CONFIG_FILES, ids=[c[0] for c in CONFIG_FILES]
)
def test_config_file_refused(
    tmp_path: Path, case: str, content: bytes, sets: list[str], code: int, fragments: list[str]
) -> None:
    p = tmp_path / "c.yaml"
    p.write_bytes(content)
    # (an alias bomb is refused by counting its distinct nodes, not expanded: 6 GB, 3 min before)
    rc, out, err = invoke("config", "show", str(p), *set_args(sets))
    line = one_line(err)
    assert rc == code and out == "", line
    for f in fragments:
        assert f in line, (f, line)


@pytest.mark.parametrize("what", ["missing", "directory"])
def test_config_path_that_is_not_a_file(tmp_path: Path, what: str) -> None:
    p = tmp_path / "nope.yaml"
    if what == "directory":
        p.mkdir()
    rc, _, err = invoke("run", str(p), "--no-record")
    assert rc == 2 and str(p) in one_line(err)


def test_good_config_still_loads(tmp_path: Path) -> None:
    """The checks refuse what is wrong, not what is merely unusual."""
    rc, out, err = invoke(
        "config", "show", "--set", "robot.speed_limit=[0.5, 0.5, 0.5, 0.5, 0.5, 0.6]",
        "--set", "robot.q0=[0, -1.5708, 3.1416, 0, 1.5708, 0]", "--set", "controller.part_jacobian=[{joint: 6}]",
        "--set", "safety.accel_limit=2.0", "--set", "robot.ip=arm-1.lab.example",
    )
    assert rc == 0, err
    assert "speed_limit:" in out and "arm-1.lab.example" in out
