"""Figures (matplotlib objects, not pixels) and report.md of robustness campaigns."""

import warnings

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.collections import QuadMesh
from matplotlib.contour import ContourSet

import robustness_plants as rp
from ude_design.report.robustness import (grid1d_figure, grid2d_figure, montecarlo_figure,
                                          worst_figure, write_report)
from ude_design.sim.robustness.campaign import run_campaign


def _run(tmp_path, table, base=rp.DOUBLE_INTEGRATOR, workers=1):
    warnings.simplefilter("ignore")
    p = rp.write(tmp_path, base, "[robustness]\n" + table)
    return run_campaign(str(p), tmp_path / "out", workers=workers)


def _labelled(ax):
    return ax.get_xlabel().strip() and ax.get_ylabel().strip()


def test_1d_grid_figure_marks_the_linear_boundary(tmp_path):
    r = _run(tmp_path, "[robustness.grid]\nb_ratio = { min = 0.5, max = 3.0, points = 11 }")
    b = r.boundary
    assert b["source"] == "fine linear grid" and len(b["crossings"]) == 1
    # the fine boundary agrees with the answer's refined edge (continuous and sampled loop)
    assert b["crossings"][0] == pytest.approx(r.summary["answers"]["b_ratio"]["linear"][1], rel=4e-3)
    fig = grid1d_figure(r)
    axes = fig.axes
    # the two metrics, then the simulated classes, each on its own row
    assert len(axes) == 3
    assert [t.get_text() for t in axes[2].get_yticklabels()] == [
        "converged", "bounded", "limit cycle", "saturated", "unstable", "infeasible"]
    assert all(_labelled(ax) or ax.get_ylabel() for ax in axes)
    assert "b_ratio" in axes[-1].get_xlabel() and "|u|" in axes[1].get_ylabel()
    lines = [ln for ln in axes[0].get_lines() if ln.get_label() == "linear boundary"]
    assert lines and lines[0].get_xdata()[0] == pytest.approx(b["crossings"][0])
    plt.close(fig)


def test_2d_parameter_map_has_nominal_point_and_boundary(tmp_path):
    r = _run(tmp_path, "[robustness.grid]\nb = { min = 0.5, max = 6.0, points = 5 }\n"
                       "b_ratio = { min = 0.4, max = 2.5, points = 4 }")
    fig = grid2d_figure(r)
    maps = [ax for ax in fig.axes if ax.get_label() != "<colorbar>"
            and any(isinstance(c, QuadMesh) for c in ax.collections)]
    assert len(maps) == 2
    for ax in maps:
        assert _labelled(ax)
        assert ax.get_xlabel().startswith("b") and "b_ratio" in ax.get_ylabel()
        stars = [ln for ln in ax.get_lines() if ln.get_marker() == "*"]
        assert stars and stars[0].get_xdata()[0] == 2.0 and stars[0].get_ydata()[0] == 1.0
        assert any(isinstance(c, ContourSet) for c in ax.collections)
    bars = [ax for ax in fig.axes if ax not in maps]
    assert len(bars) == 2 and all(ax.get_ylabel().startswith("log10") for ax in bars)
    plt.close(fig)


@pytest.mark.slow
def test_design_map_shows_eq37_and_the_implemented_loop(tmp_path):
    table = ('case = "nominal"\n[robustness.grid]\n'
             'observer_bandwidth = { min = 5.0, max = 60.0, points = 3, scale = "log" }\n'
             'tau = { min = 0.01, max = 0.2, points = 3, scale = "log" }')
    r = _run(tmp_path, table, workers=2)
    sm = r.summary
    assert sm["design_points"] == 9 and "eq37_stable_fraction" in sm
    assert all("eq37_stable" in s for s in r.samples)
    assert r.boundary["source"] == "the grid's samples"
    fig = grid2d_figure(r)
    ax = fig.axes[0]
    assert "observer_bandwidth" in ax.get_xlabel() and "tau" in ax.get_ylabel()
    assert ax.get_xscale() == "log" and ax.get_yscale() == "log"
    plt.close(fig)


@pytest.mark.slow
def test_monte_carlo_figures_and_report(tmp_path):
    table = ("samples = 30\n[robustness.parameters]\nb = { min = 0.5, max = 6.0 }\n"
             "[robustness.effects]\ndelay = { min = 0.0, max = 0.004, step = 0.002 }")
    r = _run(tmp_path, table)
    fig = montecarlo_figure(r)
    assert len(fig.axes) == 2 and all(_labelled(ax) for ax in fig.axes)
    assert all(ax.get_lines() for ax in fig.axes)
    plt.close(fig)
    fig = worst_figure(r)
    # an observer design (observer_iol_udem): y' and d are both estimated
    assert [ax.get_title() for ax in fig.axes] == ["output and reference", "rate: actual and estimated",
                                                   "control", "uncertainty d and estimate"]
    assert all(ax.get_ylabel() for ax in fig.axes)
    assert all(ax.get_xlabel() == "time (s)" for ax in fig.axes[2:])
    plt.close(fig)
    paths = write_report(r)
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)
    text = (tmp_path / "out" / "report.md").read_text()
    assert "b_ratio interval of stability" in text and "largest delay" in text
    assert "P(stable)" in text and "Wilson" in text
    for p in paths[1:]:
        assert f"]({p.name})" in text


def test_worst_sample_d_is_the_actual_uncertainty(tmp_path):
    # double integrator y'' = b u: the actual d of the UDE form is (b - b0) u_plant
    r = _run(tmp_path, "[robustness.grid]\nb = { min = 1.0, max = 3.0, points = 3 }")
    w = r.worst
    b = w["parameters"]["b"]
    np.testing.assert_allclose(w["d"][:, 0], (b - 2.0) * w["u"][:, 0], rtol=1e-9, atol=1e-12)


def test_a_legend_only_where_something_is_labelled():
    # matplotlib warns on stderr ("No artists with labels found") for an empty legend
    import warnings as _w
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from ude_design.report.robustness import _legend
    fig, (a, b) = plt.subplots(2)
    a.plot([0, 1], [0, 1])                      # no label
    b.plot([0, 1], [1, 0], label="worst")
    with _w.catch_warnings():
        _w.simplefilter("error")
        _legend(a, fontsize=8)
        _legend(b, fontsize=8)
    assert a.get_legend() is None and b.get_legend() is not None
    plt.close(fig)


def test_a_bad_table_value_is_refused_under_an_override(tmp_path, capsys):
    from ude_design.cli import main
    p = tmp_path / "p.toml"
    p.write_text('name = "integ"\n[plant]\nstates = ["x"]\ninputs = ["u"]\noutputs = ["x"]\n'
                 '[plant.dynamics]\nx = "u"\n[robustness]\nsamples = "10"\n'
                 '[robustness.parameters]\nb_ratio = { min = 0.5, max = 1.5 }\n')
    assert main(["robustness", str(p), "-o", str(tmp_path / "o"), "--samples", "4"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: [robustness].samples must be an integer >= 1, got '10'"]
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_figures_follow_the_shared_style_and_log_maps_have_labelled_ticks(tmp_path):
    """6.5 in wide at 200 dpi (1300 px PNGs), the shared fonts; a log axis spanning
    less than a decade (b from 1 to 4) still has labelled major ticks, at 1, 2 and 4 or 5."""
    from PIL import Image
    from ude_design.report.style import DPI, RC, WIDTH_IN
    r = _run(tmp_path, "[robustness.grid]\n"
                       "b = { min = 1.0, max = 4.0, points = 3, scale = \"log\" }\n"
                       "b_ratio = { min = 0.8, max = 1.2, points = 2 }")
    fig = grid2d_figure(r)
    assert tuple(fig.get_size_inches()) == (WIDTH_IN, pytest.approx(3.2))
    ax = fig.axes[0]
    fig.canvas.draw()
    lo, hi = ax.get_xlim()
    shown = [(t.get_text(), v) for t, v in zip(ax.get_xticklabels(), ax.get_xticks())
             if lo <= v <= hi and t.get_text()]
    assert [s for s, _ in shown] == ["1", "2"] or [s for s, _ in shown][:2] == ["1", "2"], shown
    assert ax.title.get_fontsize() == RC["axes.titlesize"]
    plt.close(fig)
    pngs = [p for p in write_report(r) if p.suffix == ".png"]
    assert len(pngs) == 2                       # the map and the worst sample
    for p in pngs:
        with Image.open(p) as im:
            assert im.size[0] == round(WIDTH_IN * DPI), (p.name, im.size)
