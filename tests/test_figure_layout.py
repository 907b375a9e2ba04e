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
