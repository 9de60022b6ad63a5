"""spjctl plot: the Fig. 5-like panel and the overlay, from real MCAP logs."""

from __future__ import annotations

import math
from pathlib import Path

import log_helpers
import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from typer.testing import CliRunner

from spjctl.cli import app
from spjctl.config import load_config
from spjctl.episode import run_episode
from spjctl.plot import load_run, orientation_series, plot_compare, plot_run, png_is_blank

runner = CliRunner()


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("plot_logs")
    out = {}
    for law, extra in (
        ("spjasm", ["controller.gain.input=visp"]),
        ("esm", ["controller.gain.kind=constant", "controller.gain.lam=0.5"]),
    ):
        cfg = load_config(None, [f"controller.law={law}", "scenario.roll_deg=120", "loop.threshold=1e-3", *extra])
        result, path = run_episode(cfg, d / f"{law}.mcap")
        assert result.converged and path is not None
        out[law] = path
    return out


def test_run_series_match_the_scenario(logs: dict[str, Path]) -> None:
    run = load_run(logs["spjasm"])
    th = math.radians(120)
    # cMo0 = Rz(theta) cdMo: the start features are s* turned by theta about the optical axis
    c, s = math.cos(th), math.sin(th)
    star = run.s_star.reshape(-1, 2)
    expect = np.column_stack([c * star[:, 0] - s * star[:, 1], s * star[:, 0] + c * star[:, 1]])
    assert np.allclose(run.s[0].reshape(-1, 2), expect, atol=1e-12)
    rpy = orientation_series(run)
    # the current camera frame seen from the desired one starts at Rz(-theta) and ends at identity
    assert np.allclose(rpy[0], [0.0, 0.0, -th], atol=1e-9)
    assert np.allclose(rpy[-1], 0.0, atol=0.02)  # |e| < 1e-3 leaves ~0.4 deg
    assert run.sigma[0] == 2 and run.switch_k is not None and run.sigma[-1] == 1
    assert np.all(run.cond[run.sigma == 2] == 1.0)


def _check_png(png: Path, size: tuple[int, int]) -> None:
    assert png.exists() and png.stat().st_size > 20_000
    img = mpimg.imread(str(png))
    assert img.shape[:2] == (size[1], size[0])
    assert not png_is_blank(png)
    # lines in several colours, not just black text on white
    colours = np.unique((img[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50


def _saved_figures(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """The figures written by savefig from now on (still written), to read their lines back."""
    figs: list[Figure] = []
    original = Figure.savefig

    def savefig(self: Figure, *a: object, **kw: object) -> None:
        figs.append(self)
        original(self, *a, **kw)

    monkeypatch.setattr(Figure, "savefig", savefig)
    return figs


def _recorded(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """k, |e|_2, cond and q_dot applied of the control steps, read with mcap's own reader."""
    ctrl = [c for c in log_helpers.messages(path, "/spjctl/controller") if not c.get("held")]
    cmd = {c["k"]: c for c in log_helpers.messages(path, "/spjctl/command")}
    k = np.array([c["k"] for c in ctrl])
    return (
        k,
        np.array([c["err_norm"] for c in ctrl]),
        np.array([c["cond"] for c in ctrl]),
        np.array([cmd[i]["qdot_applied"] for i in k]),
    )


def _line(ax: object, label: str) -> Line2D:
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label]  # type: ignore[attr-defined]
    return line


def test_plot_run_writes_the_panel(logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    figs = _saved_figures(monkeypatch)
    png = plot_run(logs["spjasm"], tmp_path / "panel.png")
    _check_png(png, (1800, 900))
    (fig,) = figs
    panel = {ax.get_title()[:3]: ax for ax in fig.axes}  # "(b) ...", "(e) ...", "(f) ..."
    k, err, cond, applied = _recorded(logs["spjasm"])
    # (b) the applied joint velocities, one line per joint, as recorded
    for j in range(applied.shape[1]):
        line = _line(panel["(b)"], f"q̇{j + 1}")
        np.testing.assert_array_equal(line.get_xdata(), k)
        np.testing.assert_array_equal(line.get_ydata(), applied[:, j])
    # (e) the condition number and (f) |e|_2 of every control step
    np.testing.assert_array_equal(panel["(e)"].get_lines()[0].get_ydata(), cond)
    np.testing.assert_array_equal(panel["(f)"].get_lines()[0].get_ydata(), err)
    np.testing.assert_array_equal(panel["(f)"].get_lines()[0].get_xdata(), k)
    # the mode switch is marked where sigma went from 2 to 1
    sig = [c["sigma"] for c in log_helpers.messages(logs["spjasm"], "/spjctl/controller") if not c.get("held")]
    k_switch = k[sig.index(1)]
    assert any(list(ln.get_xdata()) == [k_switch, k_switch] for ln in panel["(f)"].get_lines())


def test_plot_compare_overlays(logs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    figs = _saved_figures(monkeypatch)
    png = plot_compare([logs["esm"], logs["spjasm"]], tmp_path / "cmp.png", ["ESM", "SPJASM"])
    _check_png(png, (1800, 480))
    (fig,) = figs
    err_ax, cond_ax, energy_ax, speed_ax = fig.axes
    for name, label in (("esm", "ESM"), ("spjasm", "SPJASM")):
        k, err, cond, applied = _recorded(logs[name])
        np.testing.assert_array_equal(_line(err_ax, label).get_xdata(), k)
        np.testing.assert_array_equal(_line(err_ax, label).get_ydata(), err)
        np.testing.assert_array_equal(_line(cond_ax, label).get_ydata(), cond)
        # converged: the last (zero) command is left out of the speed curves
        assert not applied[-1].any()
        np.testing.assert_allclose(_line(energy_ax, label).get_ydata(), np.sum(applied[:-1] ** 2, axis=1), rtol=1e-15)
        np.testing.assert_array_equal(_line(speed_ax, label).get_ydata(), np.max(np.abs(applied[:-1]), axis=1))


def test_cli_plot(logs: dict[str, Path], tmp_path: Path) -> None:
    r = runner.invoke(app, ["plot", str(logs["spjasm"]), "-o", str(tmp_path / "a.png")])
    assert r.exit_code == 0 and (tmp_path / "a.png").exists()
    r = runner.invoke(app, ["plot", str(logs["esm"]), str(logs["spjasm"]), "-o", str(tmp_path / "b.png")])
    assert r.exit_code == 0 and (tmp_path / "b.png").exists()
    bad = tmp_path / "not.mcap"
    bad.write_text("hello")
    r = runner.invoke(app, ["plot", str(bad)])
    assert r.exit_code == 2 and "not an MCAP file" in r.output
    r = runner.invoke(app, ["plot", str(logs["esm"]), str(logs["spjasm"]), "-l", "only-one"])
    assert r.exit_code == 2 and "--label" in r.output
