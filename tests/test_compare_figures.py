"""The overlaid figure of ``ude-design compare`` (ude_design.report.compare_figures),
checked through matplotlib's objects, not pixels:

* one legend for the whole figure (none per panel), one entry per run, inside the
  figure;
* every run its own colour, line style and width: two runs with the same data (an
  implemented design under an ESO that tracks it closely) both stay visible, the
  earlier one wider and solid under a dashed one;
* a two-output plant: a run's outputs and inputs are told apart by a marker, named
  in the legend.
"""
from __future__ import annotations

import shutil

import matplotlib.colors as mcolors
import numpy as np
import pytest

from ude_design.design.load import design_of
from ude_design.model.plantfile import load_plant_file
from ude_design.report.compare_figures import draw_compare
from ude_design.sim.scenario import scenario_from_table, with_duration
from ude_design.sim.simulate import simulate

import test_figures as figure_tests
from test_figure_layout import _inside

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="host C compiler missing")

#: tests/test_figures.py's cart with the observer structure
CART = (figure_tests.CART.replace('"STRUCTURE"', '"observer_iol_udem"')
        .replace("EXTRA", 'observer = { poles = [-100.0, -100.0] }\nude = { tau = 0.02, order = 1 }'))

TWIN = """
name = "twin"
description = "Two decoupled double integrators: a cart (m) and a rotor (rad)"
[plant]
states  = ["x", "v", "th", "w"]
inputs  = ["F", "tq"]
outputs = ["x", "th"]
[plant.dynamics]
x = "v"
v = "F/m"
th = "w"
w = "tq/J"
[plant.nominal]
m = 2.0
J = 0.5
[design]
structure = "observer_iol_udem"
outer = { settling_time = 1.0, damping = 0.8 }
observer = { poles = [-100.0, -100.0] }
ude = { tau = 0.02, order = 1 }
sample_time = 0.001
[simulation]
duration = 0.3
initial_state = { x = 0.1, th = -0.2 }
reference = { x = "0", th = "0.1" }
"""


def _run(tmp_path, text, name):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    pf = load_plant_file(path)
    d = design_of(pf)
    sc = scenario_from_table(pf.simulation, pf.plant)
    return d, simulate(d, with_duration(sc, sc.duration))


def test_one_legend_and_two_identical_runs_both_visible(tmp_path):
    d, res = _run(tmp_path, CART, "cart")
    third = CART.replace("ude = { tau = 0.02, order = 1 }", "ude = { tau = 0.05, order = 1 }")
    d3, res3 = _run(tmp_path, third, "cart3")
    runs = [("ude (implemented)", d, res), ("eso (default)", d, res), ("ude (slow)", d3, res3)]
    fig = draw_compare(runs, "cart: step")
    # one legend, the figure's: no panel has its own
    assert [ax.get_legend() for ax in fig.axes] == [None, None, None]
    assert len(fig.legends) == 1
    assert [t.get_text() for t in fig.legends[0].get_texts()] == [r[0] for r in runs]
    _inside(fig)
    # each panel: one line per run, no two alike in colour, dash pattern or width
    for ax in fig.axes:
        lines = ax.get_lines()
        assert len(lines) == 3
        assert len({mcolors.to_hex(ln.get_color()) for ln in lines}) == 3
        assert len({str(ln.get_linestyle()) for ln in lines}) == 3
        assert lines[0].get_linestyle() == "-" and lines[1].get_linestyle() == "--"
        # the first two runs plot the same data: the one drawn first is wider, so
        # the dashed one over it leaves it visible on either side
        np.testing.assert_array_equal(lines[0].get_ydata(), lines[1].get_ydata())
        assert lines[0].get_linewidth() > lines[1].get_linewidth() + 0.5
        assert lines[0].get_zorder() <= lines[1].get_zorder()
    # the legend's handles are the lines' own styles
    for h, ln in zip(fig.legends[0].legend_handles, fig.axes[0].get_lines()):
        assert mcolors.to_hex(h.get_color()) == mcolors.to_hex(ln.get_color())
        assert h.get_linestyle() == ln.get_linestyle() and h.get_linewidth() == ln.get_linewidth()


def test_two_outputs_told_apart_by_a_marker(tmp_path):
    d, res = _run(tmp_path, TWIN, "twin")
    runs = [("ude (implemented)", d, res), ("eso (default)", d, res)]
    fig = draw_compare(runs, "twin")
    assert len(fig.legends) == 1 and all(ax.get_legend() is None for ax in fig.axes)
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert texts == ["ude (implemented)", "eso (default)", "x / F (no marker)", "th / tq"]
    _inside(fig)
    err, u = fig.axes[0].get_lines(), fig.axes[1].get_lines()
    assert len(err) == len(u) == 4                  # two runs, two outputs (inputs) each
    for lines in (err, u):
        # per run: the first output plain, the second marked, same colour and style
        for a, b in (lines[0:2], lines[2:4]):
            assert a.get_marker() in ("", "None", None) and b.get_marker() == "o"
            assert a.get_color() == b.get_color() and a.get_linestyle() == b.get_linestyle()
        assert lines[0].get_linestyle() != lines[2].get_linestyle()
    # the data are the runs' (tracking error of th: r - y)
    n = res.completed
    k = max(1, n // 2500)
    np.testing.assert_array_equal(err[1].get_ydata(), res.ref[:n:k, 3] - res.y[:n:k, 1])
