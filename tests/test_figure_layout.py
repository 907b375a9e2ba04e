"""Figure layout: every legend lies inside its figure (none is cut off at an edge)."""

import warnings

import pytest

from ude_design.report.polemap import draw_pole_map, draw_z_plane


def _inside(fig):
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    fb = fig.bbox
    for leg in fig.legends + [ax.get_legend() for ax in fig.axes if ax.get_legend()]:
        bb = leg.get_window_extent(r)
        assert fb.x0 - 0.5 <= bb.x0 and bb.x1 <= fb.x1 + 0.5, (bb, fb)
        assert fb.y0 - 0.5 <= bb.y0 and bb.y1 <= fb.y1 + 0.5, (bb, fb)


@pytest.mark.slow
@pytest.mark.parametrize("structure", ["iol", "observer_iol_udem"])
def test_pole_map_legends_fit(builtin_design, structure):
    """The single-panel s-plane map of iol (its legend was 12 px beyond both sides) and
    the two-panel one of the paper's structure."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, d, st = builtin_design("wing-rock", structure=structure)
    fig = draw_pole_map(d, st)
    if structure == "iol":
        assert len(fig.axes) == 1
    _inside(fig)
    _inside(draw_z_plane(d, st))


def test_png_holds_the_pixels_savefig_draws(tmp_path):
    """save_figure takes Agg's buffer rather than a PNG it would decode again: the file
    is the one savefig's PNG, palettised the same way, gives (a second route to it)."""
    import io

    import numpy as np
    from PIL import Image

    from ude_design.report.style import DPI, figure_style, new_figure, save_figure

    with figure_style():
        fig = new_figure(3.0)
        ax = fig.add_subplot(1, 1, 1)
        t = np.linspace(0.0, 1.0, 400)
        ax.plot(t, np.sin(9 * t), label="sin")
        ax.fill_between(t, 0, np.cos(5 * t), alpha=0.3)
        ax.legend()
        ax.set_title("a title")
        dpi = fig.dpi
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI)
    ref = Image.open(io.BytesIO(buf.getvalue())).convert("RGB")
    ref.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(
        tmp_path / "ref.png", format="PNG", compress_level=6)
    save_figure(fig, tmp_path / "ours.png")
    assert fig.dpi == dpi                      # the figure is left as it was
    assert (tmp_path / "ours.png").read_bytes() == (tmp_path / "ref.png").read_bytes()
    with Image.open(tmp_path / "ours.png") as im:
        assert im.size == ref.size == (round(6.5 * DPI), round(3.0 * DPI))


def test_log_axes_label_their_ticks_in_plain_text(tmp_path):
    """Mathtext is off in every figure (user text stays inert), so a log axis' default
    labels would print their markup ("$\\mathdefault{10^{2}}$"): they read 10², 10⁻³."""
    import numpy as np

    from ude_design.report.style import (figure_style, new_figure, plain_log_ticks,
                                         plain_tick_text, save_figure)

    assert plain_tick_text(r"$\mathdefault{10^{-3}}$") == "10\u207b\u00b3"
    assert plain_tick_text(r"$\mathdefault{10^{12}}$") == "10\u00b9\u00b2"
    assert plain_tick_text(r"$\mathdefault{2\times10^{1}}$") == "2\u00d710\u00b9"
    assert plain_tick_text(r"$\mathdefault{1}$") == "1"
    assert plain_tick_text("$5 a dollar label") == "$5 a dollar label"
    with figure_style():
        fig = new_figure(3.0)
        ax = fig.add_subplot(1, 1, 1)
        ax.loglog(np.logspace(-3, 4, 50), np.logspace(0, 2, 50))
        plain_log_ticks(fig)
        fig.canvas.draw()
        labels = [t.get_text() for t in ax.get_xticklabels() + ax.get_yticklabels()]
    assert labels and not [t for t in labels if "$" in t or "mathdefault" in t]
    # the y axis spans 1 to 100: its decades are labelled, whatever the locator thins
    assert {"10\u2070", "10\u00b2"} <= {t.get_text() for t in ax.get_yticklabels()}
    assert any(t.startswith("10\u207b") for t in labels)        # a negative exponent
    save_figure(fig, tmp_path / "f.svg")
    assert "mathdefault" not in (tmp_path / "f.svg").read_text()


def test_a_long_figure_title_is_wrapped_inside_the_figure():
    """A Monte Carlo title with its plant, case and interval ran past both edges of the
    figure: style.suptitle breaks it at spaces so that every line fits."""
    from ude_design.report.style import figure_style, new_figure, suptitle

    long = ("a_plant_with_a_long_name: Monte Carlo, 4000 samples, case step_with_noise: "
            "P(stable) = 0.825, 95 % CI [0.6805, 0.9125]")
    with figure_style():
        fig = new_figure(3.0)
        fig.add_subplot(1, 1, 1)
        t = suptitle(fig, long)
        short = suptitle(new_figure(3.0), "wing_rock: grid")
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        bb = t.get_window_extent(r)
    assert t.get_text().replace("\n", " ") == long and "\n" in t.get_text()
    assert short.get_text() == "wing_rock: grid"
    assert fig.bbox.x0 <= bb.x0 and bb.x1 <= fig.bbox.x1
