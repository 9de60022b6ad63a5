"""spjctl plot: the Fig. 5-like panel and the overlay, from real MCAP logs."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest
from typer.testing import CliRunner

from spjctl.cli import app
from spjctl.config import load_config
from spjctl.plot import load_run, orientation_series, plot_compare, plot_run, png_is_blank
from spjctl.runner import run_episode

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


def test_plot_run_writes_the_panel(logs: dict[str, Path], tmp_path: Path) -> None:
    png = plot_run(logs["spjasm"], tmp_path / "panel.png")
    _check_png(png, (1800, 900))


def test_plot_compare_overlays(logs: dict[str, Path], tmp_path: Path) -> None:
    png = plot_compare([logs["esm"], logs["spjasm"]], tmp_path / "cmp.png", ["ESM", "SPJASM"])
    _check_png(png, (1800, 480))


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
