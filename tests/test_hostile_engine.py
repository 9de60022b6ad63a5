"""Hostile input to the experiment engine (issue 10.4-10.6): sizes, names, lost clusters, kills.

Every case runs the real CLI in a subprocess and checks the exit code, one
``error:`` line naming the problem, no traceback, and what is (not) on disk.
"""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
SMALL = ["--x", "scenario.roll_deg=0,90", "--y", "scenario.tilt_deg=0", "--laws", "spjasm", "--plots", "none"]


def spjctl(*args: str, env: dict[str, str] | None = None, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "spjctl", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=timeout, env={**os.environ, "MPLBACKEND": "Agg", **(env or {})})


def one_error(r: subprocess.CompletedProcess[str], code: int, needle: str) -> str:
    assert r.returncode == code, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1, r.stderr[-2000:]
    assert needle in errors[0], errors[0]
    return errors[0]


def rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# -- 10.4: sized before expansion, refused above the cap --------------------------------------


@pytest.mark.parametrize(
    ("axes", "needle"),
    [
        (["--x", "scenario.roll_deg=0:180:2000000000", "--y", "scenario.tilt_deg=0"], "exceed the episode cap"),
        (["--x", "scenario.roll_deg=0:180:99999999999999999999999", "--y", "scenario.tilt_deg=0"], "cap"),
        (["--x", "scenario.roll_deg=0:1:1000", "--y", "scenario.tilt_deg=0:1:1001"], "exceed the cap of 1000000"),
        (["--x", "scenario.roll_deg=nan,1", "--y", "scenario.tilt_deg=0"], "must be numbers, got 'nan'"),
        (["--x", "scenario.roll_deg=.nan,1", "--y", "scenario.tilt_deg=0"], "finite"),
        (["--x", "scenario.roll_deg=0:inf:3", "--y", "scenario.tilt_deg=0"], "finite"),
        (["--x", "scenario.roll_deg=1.0e+999,2", "--y", "scenario.tilt_deg=0"], "finite"),
        (["--x", "scenario.roll_deg=0:1:-5", "--y", "scenario.tilt_deg=0"], "count must be >= 1"),
        (["--x", "scenario.roll_deg", "--y", "scenario.tilt_deg=0"], "expected FIELD="),
    ],
)
def test_sweep_sizes_and_values_refused_before_expansion(tmp_path: Path, axes: list[str], needle: str) -> None:
    out = tmp_path / "out"
    one_error(spjctl("sweep", *axes, "--laws", "esm,spjesm,spjasm", "--out", str(out)), 2, needle)
    assert not out.exists()


def test_the_cap_is_configurable(tmp_path: Path) -> None:
    r = spjctl("sweep", *SMALL, "--out", str(tmp_path / "o"), env={"SPJCTL_MAX_EPISODES": "1"})
    one_error(r, 2, "2 episodes exceed the cap of 1 (set SPJCTL_MAX_EPISODES")


def test_batch_grid_is_sized_before_it_is_expanded(tmp_path: Path) -> None:
    p = tmp_path / "huge.yaml"
    p.write_text(yaml.safe_dump({"grid": {"scenario.roll_deg": list(range(3000)),
                                          "scenario.tilt_deg": list(range(3000))},
                                 "variants": [{"name": "a"}, {"name": "b"}]}))
    one_error(spjctl("batch", str(p), "--out", str(tmp_path / "o")), 2, "18000000 episodes exceed the cap")


def test_duplicate_row_labels_are_found_among_many_rows(tmp_path: Path) -> None:
    """12,000 rows: the label check is a set, one pass (a list would be 7e7 comparisons)."""
    from spjctl.experiments.load import load_experiment
    from spjctl.experiments.spec import SweepError

    cases = [{"name": f"c{i}"} for i in range(12000)] + [{"name": "c7"}]
    p = tmp_path / "dup.yaml"
    p.write_text(yaml.safe_dump({"cases": cases}))
    with pytest.raises(SweepError, match="two rows share the label 'c7'"):
        load_experiment(p)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--workers", "0"], "--workers"),
        (["--workers", "100000"], "--workers"),
        (["--chunk", "0"], "--chunk"),
        (["--executor", "gpu"], "--executor"),
        (["--executor", "dask"], "needs --scheduler"),
        (["--plots", "some"], "--plots"),
        (["--scheduler", "not an address"], "expected tcp://HOST:PORT"),
    ],
)
def test_bad_engine_options(tmp_path: Path, args: list[str], needle: str) -> None:
    one_error(spjctl("sweep", *SMALL, "--out", str(tmp_path / "o"), *args), 2, needle)


def test_unreachable_scheduler(tmp_path: Path) -> None:
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    r = spjctl("sweep", *SMALL, "--out", str(tmp_path / "o"), "--scheduler", f"tcp://127.0.0.1:{port}",
               env={"SPJCTL_DASK_CONNECT_TIMEOUT": "2"})
    one_error(r, 2, "cannot connect")


def test_out_that_is_a_file(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("keep me")
    one_error(spjctl("sweep", *SMALL, "--out", str(f)), 2, "not a directory")
    assert f.read_text() == "keep me"


# -- 10.5: names never place files outside --out ------------------------------------------------


def _all_files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


def test_law_names_cannot_escape_out(tmp_path: Path) -> None:
    spec = tmp_path / "evil.yaml"
    spec.write_text(yaml.safe_dump({
        "x": {"field": "scenario.roll_deg", "values": [90]},
        "y": {"field": "scenario.tilt_deg", "values": [0]},
        "laws": [{"name": "../../escaped", "set": {"controller.law": "spjasm"}},
                 {"name": "/tmp/abs_escape", "set": {"controller.law": "esm", "controller.gain.kind": "constant"}},
                 {"name": "..", "set": {"controller.law": "spjasm"}}],
    }))
    work = tmp_path / "work"
    out = work / "a" / "b" / "out"
    before = _all_files(tmp_path)
    r = spjctl("sweep", str(spec), "--out", str(out), "--record", "--plots", "all", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    new = _all_files(tmp_path) - before
    assert new and all(out in p.parents for p in new), sorted(map(str, new))
    assert not Path("/tmp/abs_escape_90_0.mcap").exists()
    logs = sorted(p.name for p in (out / "logs").iterdir())
    assert len(logs) == 3 and all("/" not in n and not n.startswith(".") for n in logs), logs


def test_batch_ids_and_case_names_cannot_escape_out(tmp_path: Path) -> None:
    p = tmp_path / "exp" / "evil.yaml"
    p.parent.mkdir()
    p.write_text(yaml.safe_dump({
        "name": "../../../escaped_batch",
        "base": {"loop": {"max_iterations": 30}},
        "cases": [{"name": "../../up", "id": "../../../../tmp/x", "set": {"scenario.roll_deg": 30}}],
        "variants": [{"name": "v", "id": "../evil"}, {"name": "w", "id": "/etc/passwd"}],
    }))
    out = tmp_path / "out"
    before = _all_files(tmp_path)
    r = spjctl("batch", str(p), "--out", str(out), timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    new = _all_files(tmp_path) - before
    assert new and all(out in q.parents for q in new), sorted(map(str, new))
    assert {x.name for x in (out / "logs").iterdir()} == {"evil_tmp_x.mcap", "etc_passwd_tmp_x.mcap"}


# -- 10.6 and Ctrl-C: a run that stops keeps its rows; --resume finishes ---------------------------


def _wait_rows(out: Path, n: int, proc: subprocess.Popen[str], limit: float = 120.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit and proc.poll() is None:
        part = out / "results.partial.csv"
        if part.exists() and part.read_text().count("\n") > n:
            return
        time.sleep(0.2)
    raise AssertionError("no rows appeared")


SWEEP = ["--x", "scenario.roll_deg=0:180:10", "--y", "scenario.tilt_deg=0:40:5", "--laws", "esm,spjesm,spjasm",
         "--plots", "none"]


def test_ctrl_c_keeps_rows_and_resume_finishes(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "spjctl", "sweep", *SWEEP, "--out", str(out), "--chunk", "2",
                             "--executor", "process", "--workers", "1"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "MPLBACKEND": "Agg"})
    _wait_rows(out, 3, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err, err[-2000:]
    assert "rerun with --resume" in err
    kept = rows(out / "results.csv")
    assert 0 < len(kept) < 150 and not (out / "results.partial.csv").exists()
    r = spjctl("sweep", *SWEEP, "--out", str(out), "--resume", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"skipped {len(kept)} finished" in r.stdout
    done = rows(out / "results.csv")
    assert [int(x["index"]) for x in done] == list(range(150))
    again = {x["index"]: x for x in done}
    assert all(again[x["index"]] == x for x in kept)  # the kept rows are untouched


def test_a_lost_dask_scheduler_is_named_rows_are_kept_and_resume_finishes(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler", "--port", str(port), "--no-dashboard"]
    sched = subprocess.Popen(dask, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}",
                               "--nworkers", "1", "--nthreads", "1", "--no-dashboard"], cwd=ROOT,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    out = tmp_path / "out"
    try:
        proc = subprocess.Popen([sys.executable, "-m", "spjctl", "sweep", *SWEEP, "--out", str(out), "--chunk", "1",
                                 "--scheduler", f"tcp://127.0.0.1:{port}"], cwd=ROOT, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                env={**os.environ, "MPLBACKEND": "Agg", "SPJCTL_DASK_CONNECT_TIMEOUT": "60"})
        _wait_rows(out, 3, proc, limit=180)
        sched.kill()
        _, err = proc.communicate(timeout=180)
    finally:
        for p in (sched, worker):
            p.kill()
            p.wait(timeout=30)
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert proc.returncode == 1 and "Traceback" not in err, err[:600]
    assert len(errors) == 1 and "dask:" in errors[0] and "rerun with --resume" in errors[0], errors
    kept = rows(out / "results.csv")
    assert 0 < len(kept) < 150
    r = spjctl("sweep", *SWEEP, "--out", str(out), "--resume", timeout=300)
    assert r.returncode == 0 and f"skipped {len(kept)} finished" in r.stdout, r.stderr[-2000:]
    assert [int(x["index"]) for x in rows(out / "results.csv")] == list(range(150))
