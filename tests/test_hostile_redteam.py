"""Red-team probes of the CLI as a careless or hostile user runs it (each a defect found on main).

Each case runs the real ``spjctl`` command and asserts the exit code, a one-line message on
stderr and no traceback.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_helpers import spjctl

from spjctl.record import read_log


def one_line(stderr: str) -> str:
    lines = [ln for ln in stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.mark.parametrize(
    ("sets", "reason"),
    [
        (["robot.fake.silence_at_s=1.0"], "timeout"),  # a call times out first (80 ms < 1 s session)
        (["robot.fake.silence_at_s=1.0", "robot.session_timeout_ms=50"], "connection_lost"),
    ],
)
def test_a_stop_that_never_reached_the_arm_is_said_on_the_failure_line(
    tmp_path: Path, sets: list[str], reason: str
) -> None:
    # Before: only "run failed: <reason> (...)", wrapped over two lines, with no word that the Stop
    # was never acknowledged and the real arm may still move.
    log = tmp_path / "silent.mcap"
    args = ["run", "--driver", "kortex-fake", "-q", "--log", str(log)]
    for s in sets:
        args += ["--set", s]
    p = spjctl(*args)
    assert p.returncode == 1 and "Traceback" not in p.stderr
    line = one_line(p.stderr)
    assert line.startswith(f"run failed: {reason} (")
    assert "Stop NOT confirmed: the arm may still be moving, use the emergency stop" in line
    stops = [m["data"] for m in read_log(log).messages["/spjctl/events"] if m["kind"] == "safety_stop"]
    assert len(stops) == 1 and stops[0]["stop_delivered"] is False


def test_a_delivered_stop_is_not_called_unconfirmed(tmp_path: Path) -> None:
    p = spjctl("run", "--driver", "kortex-fake", "-q", "--no-record", "--set", "loop.max_iterations=5")
    assert p.returncode == 1 and "Traceback" not in p.stderr
    line = one_line(p.stderr)
    assert line.startswith("run failed: budget (5 iterations)") and "NOT confirmed" not in line


def test_a_fake_journal_naming_an_existing_file_never_truncates_it(tmp_path: Path) -> None:
    # Before: exit 0 and the user's log (here a stand-in) was replaced by the fake's JSON lines.
    victim = tmp_path / "my_run.mcap"
    victim.write_bytes(b"\x89MCAP0\r\nprecious")
    p = spjctl("run", "--driver", "kortex-fake", "--no-record", "--set", f"robot.fake.journal={victim}")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    line = one_line(p.stderr)
    assert "robot.fake.journal" in line and str(victim) in line and "exists" in line
    assert victim.read_bytes() == b"\x89MCAP0\r\nprecious"


@pytest.mark.parametrize("command", [["info"], ["replay"], ["replay", "--resim"], ["plot"]])
@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_device_given_as_a_log_is_refused_not_read_forever(command: list[str], device: str) -> None:
    # Before: read_bytes() of /dev/zero until the test's timeout (and memory) ran out.
    p = spjctl(*command, device)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert one_line(p.stderr) == f"error: {device}: a device or socket, not a log file"


def test_a_log_pipe_is_read_like_cat_reads_it(tmp_path: Path) -> None:
    # The device check must not refuse a pipe (`spjctl info <(...)`): a FIFO with a writer is read.
    import os
    import threading

    from spjctl.record import read_log

    golden = Path(__file__).parent.parent / "logs" / "golden" / "esm_140.mcap"
    fifo = tmp_path / "log.fifo"
    os.mkfifo(fifo)
    feeder = threading.Thread(target=lambda: fifo.write_bytes(golden.read_bytes()))
    feeder.start()
    data = read_log(fifo)
    feeder.join(timeout=10)
    assert data.complete
    assert {t: len(m) for t, m in data.messages.items()} == {t: len(m) for t, m in read_log(golden).messages.items()}


@pytest.mark.parametrize("kind", ["devnull", "fifo"])
def test_a_log_that_is_not_a_regular_file_is_refused_even_with_overwrite(tmp_path: Path, kind: str) -> None:
    # Before: --log /dev/null --overwrite said only "error: Invalid argument" (ftruncate), and a
    # FIFO without a reader hung the run in open() forever.
    import os

    if kind == "devnull":
        target = "/dev/null"
        want = "error: /dev/null: not a regular file (a device or pipe): a log is written to a file"
    else:
        target = str(tmp_path / "log.fifo")
        os.mkfifo(target)
        want = f"error: {target}: cannot create the log: No such device or address"
    p = spjctl("run", "-q", "--overwrite", "--log", target, "--set", "loop.max_iterations=3")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert one_line(p.stderr) == want


def test_ctrl_c_while_the_cli_imports_is_one_line_not_a_traceback() -> None:
    # Before: a KeyboardInterrupt traceback from inside click/yaml/pydantic's import (the CLI's
    # imports take over a second on a loaded machine). The interrupt is raised at a known point:
    # the first import of spjctl.cli, by a meta-path hook of the child.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "class Hook:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'spjctl.cli':\n"
        "            raise KeyboardInterrupt\n"
        "sys.meta_path.insert(0, Hook())\n"
        "sys.argv = ['spjctl', 'run', '--no-record']\n"
        "import runpy; runpy.run_module('spjctl', run_name='__main__')\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 130 and "Traceback" not in p.stderr
    assert one_line(p.stderr) == "interrupted while starting; nothing was run"


@pytest.mark.parametrize("command", ["batch", "sweep"])
@pytest.mark.parametrize("driver", ["kortex", "kortex-fake"])
def test_an_experiment_on_a_real_arm_driver_is_refused_before_any_episode(
    tmp_path: Path, command: str, driver: str
) -> None:
    # Before: `batch --workers 2 --set driver=kortex` built one Kortex session per worker (two
    # controllers on one arm, each episode jumping to its own start pose); here it failed only
    # because kortex_api is absent, with 7 lines and exit 1.
    out = tmp_path / "out"
    if command == "batch":
        exp = tmp_path / "exp.yaml"
        exp.write_text("name: e\nbase: {loop: {max_iterations: 5}}\ngrid: {scenario.roll_deg: [90, 180]}\n"
                       "variants:\n  - {name: SPJASM, id: spjasm, set: {controller.law: spjasm}}\n")
        args = ["batch", str(exp), "--workers", "2"]
    else:
        args = ["sweep", "--x", "scenario.roll_deg=90:180:2", "--y", "scenario.tilt_deg=0:10:2", "--laws", "esm"]
    p = spjctl(*args, "--out", str(out), "--plots", "none", "--set", f"driver={driver}")
    assert p.returncode == 2 and "Traceback" not in p.stderr
    line = one_line(p.stderr)
    assert line.endswith(f"driver: '{driver}' is a real arm (or stands in for one); experiments run simulator "
                         "drivers only")
    assert not list(out.rglob("*.mcap")) and not (out / "e" / "results.csv").exists()
