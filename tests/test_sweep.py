"""spjctl sweep: axes, law presets, bad input before any episode, a real small sweep, CSV order, PNGs."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from spjctl.config import validate
from spjctl.experiments.expand import episodes
from spjctl.experiments.load import load_sweep
from spjctl.experiments.render.heatmap import replot, write_plots
from spjctl.experiments.rows import columns
from spjctl.experiments.run import run_experiment
from spjctl.experiments.spec import LAW_PRESETS, SweepError, parse_axis, parse_values, sweep_yaml

ROOT = Path(__file__).parent.parent
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

#: A small real sweep: exact 0 deg (already at the goal), 90 deg, exact 180 deg (ESM's equilibrium, left by round-off).
SMALL = ("scenario.roll_deg=0,90,180", "scenario.tilt_deg=0,5", "esm,spjesm,spjasm", ["loop.max_iterations=600"])


def small_sweep():
    x, y, laws, sets = SMALL
    return load_sweep(None, x, y, laws, None, sets)


def run_sweep(exp, out, plots=True, **kw):
    """The engine as `spjctl sweep` drives it: rows streamed, heat maps at the end."""

    def render(exp, out, grid, s):
        if plots:
            s.pngs = write_plots(exp, grid, out)

    return run_experiment(exp, out, render=render, **kw)


def config_of(exp, law: str, x: float, y: float) -> dict:
    for ep in episodes(exp):
        if ep.law == law and ep.row_values["scenario.roll_deg"] == x and ep.row_values["scenario.tilt_deg"] == y:
            return ep.config
    raise KeyError((law, x, y))


def test_axis_values_inclusive_linspace_lists_and_errors() -> None:
    assert parse_values("0:180:19", "x") == tuple(float(v) for v in range(0, 181, 10))
    assert parse_values("0:40:9", "y")[1] == 5.0
    assert parse_values("1,2.5,4", "x") == (1.0, 2.5, 4.0)
    assert parse_values([3, 4], "x") == (3.0, 4.0)
    assert parse_axis("scenario.tilt_deg=7", "--y").values == (7.0,)
    for bad in ("0:10", "a:b:3", "0:1:0", "x,y", ""):
        with pytest.raises(SweepError):
            parse_values(bad, "--x")
    with pytest.raises(SweepError, match="FIELD="):
        parse_axis("scenario.roll_deg", "--x")
    # An empty item was silently dropped: "1,,2" swept 2 values, "1,2," too.
    for bad, which in (("1,,2", "value 2 of 3"), ("1,2,", "value 3 of 3"), (",5", "value 1 of 2"), (" , ", "value 1")):
        with pytest.raises(SweepError, match=which):
            parse_values(bad, "--x")
    with pytest.raises(SweepError, match="value 2 of 3 is empty"):
        parse_axis("scenario.roll_deg=0,,180", "--x")


def test_law_presets_are_the_papers_table_1_settings() -> None:
    sw = small_sweep()
    sw = load_sweep(None, "scenario.roll_deg=0,140", "scenario.tilt_deg=0,5", "esm,spjesm,spjasm", None,
                    ["loop.max_iterations=600"])
    cfgs = {law.name: validate(config_of(sw, law.name, 140.0, 5.0), "t") for law in sw.variants}
    esm, spjesm, spjasm = cfgs["esm"].controller, cfgs["spjesm"].controller, cfgs["spjasm"].controller
    assert esm.law == "esm" and esm.gain.kind == "constant" and esm.gain.lam == 0.5
    assert spjesm.law == "spjesm" and spjesm.gain.lam == 0.5 and spjesm.alpha == 0.75
    assert spjasm.law == "spjasm" and (spjasm.gain.lam0, spjasm.gain.lam_inf, spjasm.gain.slope0) == (3.0, 0.3, 10.0)
    assert spjasm.alpha == 1.0 and spjasm.epsilon_deg == 45.0
    for c in cfgs.values():  # the axes and the base --set reach every episode; no MCAP by default
        assert c.scenario.roll_deg == 140.0 and c.scenario.tilt_deg == 5.0
        assert c.loop.max_iterations == 600 and c.record.enabled is False
    assert set(LAW_PRESETS) >= {"esm", "spjesm", "spjasm", "mesm", "mjp"}
    assert small_sweep().size == 18 and sw.size == 12


def test_bad_input_fails_before_any_episode(tmp_path: Path) -> None:
    with pytest.raises(SweepError, match=r"scenario\.rol_deg"):
        load_sweep(None, "scenario.rol_deg=0:180:3", "scenario.tilt_deg=0", "esm", None, [])
    with pytest.raises(SweepError, match=r"unknown law 'ems'.*esm"):
        load_sweep(None, "scenario.roll_deg=0", "scenario.tilt_deg=0", "ems", None, [])
    with pytest.raises(SweepError, match="same field"):
        load_sweep(None, "scenario.roll_deg=0", "scenario.roll_deg=1", "esm", None, [])
    spec = tmp_path / "bad.yaml"
    spec.write_text("x: {field: scenario.roll_deg, values: [0, 90]}\ny: {field: target.half_size, values: [-1]}\n")
    with pytest.raises(SweepError, match=r"bad.yaml.*target.half_size"):
        load_sweep(spec, None, None, None, None, [])
    # The command line: one line naming the field, exit 2, nothing written.
    out = tmp_path / "out"
    r = subprocess.run(
        [sys.executable, "-m", "spjctl", "sweep", "--x", "scenario.roll_deg=0:180:3", "--y",
         "controller.gain.lam=abc", "--laws", "esm", "--out", str(out)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert r.returncode == 2, r.stderr
    assert "controller.gain.lam" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not out.exists()


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


_RSS_BEFORE_MB = 0.0  # set by small_result, before its sweep


@pytest.fixture(scope="module")
def small_result(tmp_path_factory: pytest.TempPathFactory):
    global _RSS_BEFORE_MB
    _RSS_BEFORE_MB = _maxrss_mb()
    out = tmp_path_factory.mktemp("sweep")
    sw = small_sweep()
    seen: list[int] = []
    summary = run_sweep(sw, out, workers=2, on_row=lambda r, n, total: seen.append(int(r["index"])))
    return sw, summary, seen, out


def _maxrss_mb() -> float:
    """The largest of this process's and its children's peak RSS so far (MB): the summary's peaks
    are these counters (ru_maxrss, never reset), so they include what the suite ran before."""
    import resource

    return max(resource.getrusage(who).ru_maxrss for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)) / 1024.0


def test_small_sweep_outcomes_and_grid_order(small_result) -> None:
    _, summary, seen, out = small_result
    rows = read_rows(summary.csv)
    assert list(rows[0]) == columns(small_result[0])
    assert [int(r["index"]) for r in rows] == list(range(18))  # grid order, whatever the finishing order
    assert sorted(seen) == list(range(18)) and summary.episodes == 18
    assert not (out / "results.partial.csv").exists()
    cell = {(r["law"], float(r["x"]), float(r["y"])): r for r in rows}
    for law in ("esm", "spjesm", "spjasm"):
        # At 0 deg, 0 tilt the start is the goal: e = 0, converged on the first step.
        r = cell[(law, 0.0, 0.0)]
        assert r["reason"] == "converged" and r["iterations"] == "1"
        assert cell[(law, 90.0, 0.0)]["converged"] == "1"
    # Exact 180 deg is an equilibrium of ESM (symmetric error, ~0 command): round-off alone pushes it
    # off (the float64 model keeps it), growing until the command saturates (thousands of rad/s
    # commanded), and it converges late; the roll-first laws leave it deterministically (tie break).
    esm180 = cell[("esm", 180.0, 0.0)]
    assert esm180["reason"] == "converged" and float(esm180["max_qdot_cmd"]) > 100.0
    assert int(esm180["iterations"]) > int(cell[("esm", 90.0, 0.0)]["iterations"])
    assert esm180["id"] in {i for i, _ in summary.notes}  # and the engine names it
    for law in ("spjesm", "spjasm"):
        r = cell[(law, 180.0, 0.0)]
        assert r["reason"] == "converged" and int(r["rfm_iterations"]) > 0 and float(r["retreat_mm"]) < 1.0
    conv = {p["law"]: p["converged"] for p in summary.per_law}
    assert conv == {"esm": 6, "spjesm": 6, "spjasm": 6}


def test_small_sweep_writes_a_png_per_law_and_metric(small_result) -> None:
    summary = small_result[1]
    names = sorted(p.name for p in summary.pngs)
    expected = sorted([f"{law}_{m}.png" for law in ("esm", "spjesm", "spjasm")
                       for m in ("outcome", "iterations", "max_qdot", "retreat")] + ["overview.png"])
    assert names == expected
    for p in summary.pngs:
        assert p.read_bytes()[:8] == PNG_MAGIC and p.stat().st_size > 5000
    # The sweep's own memory: under 1 GB, or within 256 MB of what the suite's process (and the
    # children it forked, which start at its size) had reached before it (the counters are peaks
    # over the process's life: the whole suite ran in it first).
    bound = max(1024.0, _RSS_BEFORE_MB + 256.0)
    assert summary.peak_rss_main_mb < bound and summary.peak_rss_worker_mb < bound


def test_replot_from_the_csv(small_result, tmp_path: Path) -> None:
    sw, summary, _, out = small_result
    (out / "sweep.yaml").write_text(sweep_yaml(sw))
    before = {p.name: p.stat().st_mtime_ns for p in summary.pngs}
    pngs = replot(out)
    assert sorted(p.name for p in pngs) == sorted(before)
    with pytest.raises(SweepError, match="not found"):
        replot(tmp_path)


def test_sweep_yaml_file_and_custom_law(tmp_path: Path) -> None:
    spec = tmp_path / "s.yaml"
    spec.write_text(
        "base: {loop: {max_iterations: 50}}\n"
        "x: {field: scenario.roll_deg, values: '120:160:3'}\n"
        "y: {field: scenario.translation, values: [0]}\n"
        "laws: [spjasm, {name: spjasm60, set: {controller.epsilon_deg: 60}}]\n"
    )
    with pytest.raises(SweepError):  # translation is a 3-vector: a number is the wrong type
        load_sweep(spec, None, None, None, None, [])
    sw = load_sweep(spec, None, "scenario.tilt_deg=0", None, None, [])
    assert [lw.name for lw in sw.variants] == ["spjasm", "spjasm60"]
    assert np.allclose(sw.plot_axes[0].values, [120, 140, 160])
    assert validate(config_of(sw, "spjasm60", 140.0, 0.0), "t").controller.epsilon_deg == 60.0
    assert validate(config_of(sw, "spjasm60", 140.0, 0.0), "t").loop.max_iterations == 50


def test_record_writes_one_log_per_episode(tmp_path: Path) -> None:
    from spjctl.record import read_log

    sw = load_sweep(None, "scenario.roll_deg=90,180", "scenario.tilt_deg=0", "spjasm", None, [])
    run_sweep(sw, tmp_path, workers=1, record=True)
    logs = sorted((tmp_path / "logs").glob("*.mcap"))
    assert len(logs) == 2
    assert all(read_log(p).complete for p in logs)
