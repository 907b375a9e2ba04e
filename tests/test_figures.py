"""Time-response figures (ude_design.report.figures) on plants beyond the paper's.

Checked through matplotlib's objects (axis labels, titles, legend texts, the
plotted data), not pixels:

* a two-output plant (a cart in metres driven by a force and a rotor in radians
  driven by a torque, two decoupled double integrators): one panel row per
  output, every label names its own output or input with its own unit, and
  each row plots that output's data (not the last output's);
* a plant whose outputs have relative degrees 2 and 1 (a cart and a heater):
  the heater's row has a note where its rate would be;
* a tank of relative degree 1: three panels, none empty, and nothing is
  warned (warnings are errors here);
* the files: PNG at the documented resolution, SVG as an option, both
  byte-identical when written twice.
"""
from __future__ import annotations

import shutil
from pathlib import Path
import struct
import warnings

import numpy as np
import pytest

from ude_design.design.load import design_of
from ude_design.model.plantfile import load_plant_file
from ude_design.report import figures, style
from ude_design.sim.scenario import scenario_from_table, with_duration
from ude_design.sim.simulate import simulate

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None,
                                reason="host C compiler missing")

TWIN = """
name = "twin"
description = "Two decoupled double integrators: a cart (m) and a rotor (rad)"
[plant]
states  = ["x", "v", "th", "w"]
inputs  = ["F", "tq"]
outputs = ["x", "th"]
[plant.units]
x = "m"
v = "m/s"
th = "rad"
w = "rad/s"
F = "N"
tq = "N m"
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
duration = 0.5
initial_state = { x = 0.1, th = -0.2 }
reference = { x = "0", th = "0.1" }
"""

MIXED = """
name = "mixed"
description = "A cart (relative degree 2) and a heater (relative degree 1)"
[plant]
states  = ["x", "v", "T"]
inputs  = ["F", "P"]
outputs = ["x", "T"]
output_names = ["pos", "temp"]
[plant.units]
pos = "m"
temp = "K"
F = "N"
P = "W"
[plant.dynamics]
x = "v"
v = "F/m"
T = "(-T + P)/c"
[plant.nominal]
m = 2.0
c = 5.0
[design]
structure = "observer_iol_udem"
outer = { settling_time = 1.0, damping = 0.8 }
observer = [{ poles = [-100.0, -100.0] }, { poles = [-100.0] }]
ude = { tau = 0.01, order = 1 }
[simulation]
duration = 0.5
initial_state = { x = 0.1, T = 1.0 }
reference = { pos = "0", temp = "0.5" }
"""

TANK = (Path(__file__).resolve().parents[1] / "examples" / "tank.toml").read_text()


def run(tmp_path, text, name):
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    pf = load_plant_file(path)
    d = design_of(pf)
    sc = scenario_from_table(pf.simulation, pf.plant)
    return d, simulate(d, with_duration(sc, sc.duration))


def rows_of(fig, ncols):
    axes = fig.axes
    assert len(axes) % ncols == 0
    return [axes[i:i + ncols] for i in range(0, len(axes), ncols)]


def legend_texts(ax):
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg else []


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


# --------------------------------------------------------------------------- MIMO
@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    return run(tmp_path_factory.mktemp("twin"), TWIN, "twin")


def test_mimo_one_row_per_output_with_its_own_names_and_units(twin):
    d, res = twin
    fig = figures.draw_case(d, res, "twin")
    rows = rows_of(fig, 4)
    assert len(rows) == 2
    want = [("x (m)", "x' (m/s)", "F (N)", "d_x (m/s^2)"),
            ("th (rad)", "th' (rad/s)", "tq (N m)", "d_th (rad/s^2)")]
    for row, labels in zip(rows, want):
        assert tuple(ax.get_ylabel() for ax in row) == labels
        for ax in row:
            assert ax.get_lines() and legend_texts(ax)
    assert [ax.get_title() for ax in rows[0]] == list(figures.MIMO_PANELS)
    assert legend_texts(rows[0][0]) == ["x", "reference"]
    assert legend_texts(rows[1][0]) == ["th", "reference"]
    assert legend_texts(rows[0][2]) == ["F"] and legend_texts(rows[1][2]) == ["tq"]
    assert legend_texts(rows[1][3]) == ["actual", "estimated"]
    for ax in rows[-1]:
        assert ax.get_xlabel() == "time (s)"
    # each row plots its own output, input and estimate (the run's data, thinned)
    n = res.completed
    for i, row in enumerate(rows):
        for ax, data in ((row[0], res.y[:n, i]), (row[2], res.u[:n, i]), (row[3], res.d_hat[:n, i])):
            line = ax.get_lines()[-1] if ax is row[3] else ax.get_lines()[0]
            x = np.asarray(line.get_xdata())
            k = np.round(x / d.sample_time).astype(int)
            np.testing.assert_array_equal(np.asarray(line.get_ydata()), data[k])
    # the two rows really differ (x starts at 0.1 m, th at -0.2 rad)
    assert rows[0][0].get_lines()[0].get_ydata()[0] == pytest.approx(0.1)
    assert rows[1][0].get_lines()[0].get_ydata()[0] == pytest.approx(-0.2)


def test_mimo_figure_file(twin, tmp_path):
    d, res = twin
    path = figures.case_figure(d, res, tmp_path / "twin.png", "twin")
    w, h = png_size(path)
    assert (w, h) == (round(7.5 * style.DPI), round((1.1 + 1.9 * 2) * style.DPI))
    assert 5_000 < path.stat().st_size < 200_000


def test_mixed_relative_degrees_note_where_no_rate(tmp_path):
    d, res = run(tmp_path, MIXED, "mixed")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = figures.draw_case(d, res, "mixed")
    rows = rows_of(fig, 4)
    pos, temp = rows
    assert pos[1].axison and pos[1].get_ylabel() == "pos' (m/s)"
    assert not temp[1].axison and not temp[1].get_lines()
    assert "temp: relative degree 1" in temp[1].texts[0].get_text()
    assert temp[0].get_ylabel() == "temp (K)" and temp[3].get_ylabel() == "d_temp (K/s)"
    assert pos[3].get_ylabel() == "d_pos (m/s^2)"
    # the column's time axis is labelled on the panel above the note
    assert pos[1].get_xlabel() == "time (s)"


# --------------------------------------------------------------------------- relative degree 1
def test_relative_degree_1_shows_what_exists_without_warnings(tmp_path):
    d, res = run(tmp_path, TANK, "tank")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fig = figures.draw_case(d, res, "tank")
        path = figures.case_figure(d, res, tmp_path / "tank.png", "tank")
        svg = figures.case_figure(d, res, tmp_path / "tank.svg", "tank")
    axes = fig.axes
    assert [ax.get_title() for ax in axes] == [figures.PANELS[0], figures.PANELS[2], figures.PANELS[3]]
    assert [ax.get_ylabel() for ax in axes] == ["h (m)", "q (m^3/s)", "d (m/s)"]
    for ax in axes:
        assert ax.get_lines() and legend_texts(ax)
    assert axes[-1].get_xlabel() == "time (s)"
    assert png_size(path) == (round(style.WIDTH_IN * style.DPI), round(6.0 * style.DPI))
    text = svg.read_text()
    assert text.startswith("<?xml") and "<svg" in text


@pytest.mark.slow
def test_files_are_byte_identical_when_written_twice(twin, tmp_path):
    d, res = twin
    for ext in ("png", "svg"):
        a = figures.case_figure(d, res, tmp_path / f"a.{ext}", "twin").read_bytes()
        b = figures.case_figure(d, res, tmp_path / f"b.{ext}", "twin").read_bytes()
        assert a == b, ext


def test_unknown_format_is_refused(twin, tmp_path):
    d, res = twin
    with pytest.raises(ValueError, match="png, svg"):
        figures.case_figure(d, res, tmp_path / "x.jpg", "twin")


# --------------------------------------------------------------------------- panel titles
CART = """
name = "cart"
description = "A cart on a track (a double integrator in metres, driven by a force)"
[plant]
states  = ["x", "v"]
inputs  = ["F"]
outputs = ["x"]
[plant.units]
x = "m"
v = "m/s"
F = "N"
[plant.dynamics]
x = "v"
v = "F/m"
[plant.nominal]
m = 2.0
[design]
structure = "STRUCTURE"
outer = { settling_time = 1.0, damping = 0.8 }
EXTRA
sample_time = 0.001
[simulation]
duration = 0.3
initial_state = { x = 0.1 }
reference = { x = "0" }
"""


@pytest.mark.parametrize("structure, extra, titles", [
    # an observer estimates y' and the UDE estimates d: both are named
    ("observer_iol_udem", 'observer = { poles = [-100.0, -100.0] }\nude = { tau = 0.02, order = 1 }',
     ["output and reference", "rate: actual and estimated", "control", "uncertainty d and estimate"]),
    # the controller's y' is not plotted (iol_ude: the states are measured), d is estimated
    ("iol_ude", "ude = { tau = 0.02, order = 1 }",
     ["output and reference", "rate: actual", "control", "uncertainty d and estimate"]),
    # nothing is estimated: no title says so
    ("iol", "",
     ["output and reference", "rate: actual", "control", "uncertainty d"]),
])
def test_panel_titles_name_only_what_is_estimated(tmp_path, structure, extra, titles):
    text = CART.replace("STRUCTURE", structure).replace("EXTRA", extra)
    d, res = run(tmp_path, text, f"cart_{structure}")
    fig = figures.draw_case(d, res, "cart")
    assert [ax.get_title() for ax in fig.axes] == titles
    b, dd = fig.axes[1], fig.axes[3]
    kind = titles[1].split("and ")[-1] if " and " in titles[1] else None
    assert legend_texts(b) == ["x' actual"] + ([f"x' {kind}"] if kind else [])
    assert legend_texts(dd) == (["d actual", "d estimated"] if d.estimates_d else ["d actual"])
    if not d.estimates_d:
        assert not any("estimate" in ax.get_title() for ax in fig.axes)
