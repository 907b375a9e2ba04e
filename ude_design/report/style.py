"""One look for every figure: print sizes, fonts, resolution, small files.

Figures are drawn at the size they print: :data:`WIDTH_IN` (6.5 in, the text
width of a letter or A4 page), with fonts of 8.5-11 pt at that size
(:data:`RC`). PNG files are rendered at :data:`DPI` (200 dots per inch) and
stored with a 256-colour palette (Pillow, matplotlib's own image library),
which keeps a four-panel figure under about 100 kB; SVG is the vector option.
Both are byte-identical across runs (no time stamps, fixed SVG ids).

Figures are :class:`matplotlib.figure.Figure` objects drawn without pyplot,
so nothing global is touched and no figure is left open.
"""

from __future__ import annotations

import re
import warnings
from contextlib import contextmanager
from pathlib import Path

import matplotlib
from matplotlib.ticker import LogFormatterSciNotation
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.backends.backend_svg import FigureCanvasSVG
from matplotlib.figure import Figure

__all__ = ["DPI", "WIDTH_IN", "RC", "INERT_TEXT", "FORMATS", "figure_style", "new_figure", "save_figure",
           "check_format", "plain_tick_text", "PlainLogFormatter", "plain_log_ticks", "suptitle"]

#: Resolution of PNG files (dots per inch at the figure's print size).
DPI = 200
#: Width of a full-width figure, inches (its print size).
WIDTH_IN = 6.5
#: Figure formats: the default PNG and the vector option.
FORMATS = ("png", "svg")

#: User text (units, descriptions, case titles, labels) is never parsed as mathtext:
#: a ``$`` in a label is a dollar sign (docs/security.md). Part of :data:`RC`.
INERT_TEXT = {"text.parse_math": False}

#: Font sizes (points at the print size) and line styles of every figure.
RC = {
    **INERT_TEXT,
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "xtick.labelsize": 8.5,
    "ytick.labelsize": 8.5,
    "legend.fontsize": 8.0,
    "figure.titlesize": 11.0,
    "legend.framealpha": 0.85,
    "legend.handlelength": 2.2,
    "lines.linewidth": 1.3,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.6,
    "axes.linewidth": 0.8,
    "svg.hashsalt": "ude-design",
    "svg.fonttype": "path",
}


@contextmanager
def figure_style():
    """Matplotlib settings of :data:`RC` for the duration of a ``with`` block."""
    with matplotlib.rc_context(RC):
        yield


def new_figure(height_in: float, width_in: float = WIDTH_IN) -> Figure:
    """A figure of the given print size (call inside :func:`figure_style`)."""
    fig = Figure(figsize=(width_in, height_in))
    FigureCanvasAgg(fig)
    return fig


_SUPERSCRIPT = str.maketrans("0123456789-\N{MINUS SIGN}+", "\u2070\u00b9\u00b2\u00b3\u2074\u2075"
                             "\u2076\u2077\u2078\u2079\u207b\u207b\u207a")


def plain_tick_text(label: str) -> str:
    """A log axis' tick label ``$\\mathdefault{10^{-3}}$`` as plain text, ``10\u207b\u00b3``
    (``2\u00d710\u00b2`` for a minor tick), since mathtext is off for every figure
    (:data:`INERT_TEXT`): unparsed, the label would print its markup."""
    m = re.fullmatch(r"\$\\mathdefault\{(.*)\}\$", label)
    if not m:
        return label
    body = re.sub(r"\^\{([^{}]*)\}", lambda g: g.group(1).translate(_SUPERSCRIPT), m.group(1))
    return body.replace("\\times", "\u00d7").replace("{", "").replace("}", "")


class PlainLogFormatter(LogFormatterSciNotation):
    """Matplotlib's log-axis labels (the same ticks, the same choice of which to label),
    written by :func:`plain_tick_text` without mathtext."""

    def __call__(self, x, pos=None):
        return plain_tick_text(super().__call__(x, pos))


def plain_log_ticks(fig: Figure) -> None:
    """Give every log (and symlog) axis of ``fig`` :class:`PlainLogFormatter`, keeping each
    formatter's settings (:func:`save_figure` does this before drawing)."""
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for get, put in ((axis.get_major_formatter, axis.set_major_formatter),
                             (axis.get_minor_formatter, axis.set_minor_formatter)):
                f = get()
                if isinstance(f, LogFormatterSciNotation) and not isinstance(f, PlainLogFormatter):
                    new = PlainLogFormatter.__new__(PlainLogFormatter)
                    new.__dict__.update(f.__dict__)
                    put(new)


def suptitle(fig: Figure, text: str, **kwargs):
    """``fig.suptitle(text)``, broken into lines at spaces (never inside ``name = value``)
    where one line would be wider than 96 % of the figure (measured with the figure's
    renderer at its font size), so a long plant name, case or parameter list is never cut
    at the edges."""
    t = fig.suptitle(text, **kwargs)
    renderer = fig.canvas.get_renderer()
    room = 0.96 * fig.bbox.width
    width = t.get_window_extent(renderer).width
    if width > room and len(text) > 1:
        import textwrap
        chars = max(12, int(len(text) * room / width))
        glued = text.replace(" = ", "\u00a0=\u00a0")     # "name = value" stays on one line
        lines = textwrap.wrap(glued, chars, break_long_words=False, break_on_hyphens=False)
        t.set_text("\n".join(lines).replace("\u00a0", " "))
    return t


def check_format(fmt: str) -> str:
    """``fmt`` if it is one of :data:`FORMATS`.

    Raises
    ------
    ValueError
        Any other format.
    """
    if fmt not in FORMATS:
        raise ValueError(f"figure format {fmt!r} is not supported; valid: {', '.join(FORMATS)}")
    return fmt


def save_figure(fig: Figure, path: str | Path, fmt: str | None = None) -> Path:
    """Write ``fig`` to ``path`` (PNG or SVG by the suffix, or ``fmt``) and return the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : str or Path
        ``*.png`` (palette PNG at :data:`DPI`) or ``*.svg``.
    fmt : str, optional
        ``"png"`` or ``"svg"`` whatever the suffix (a temporary name).

    Returns
    -------
    Path

    Raises
    ------
    ValueError
        A suffix other than ``.png`` or ``.svg``.
    """
    path = Path(path)
    fmt = check_format(fmt or path.suffix.lstrip(".").lower())
    plain_log_ticks(fig)
    with figure_style(), warnings.catch_warnings():
        # layout warnings are about looks, not results; nothing reaches stderr
        warnings.simplefilter("ignore", UserWarning)
        if fmt == "svg":
            FigureCanvasSVG(fig)
            fig.savefig(path, format="svg", metadata={"Date": None, "Creator": None})
        else:
            from PIL import Image
            # the RGBA buffer Agg draws at DPI: the pixels savefig would write, without
            # encoding a PNG only to decode it again (a third of the figure's cost)
            canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
            dpi = fig.dpi
            fig.set_dpi(DPI)
            try:
                canvas.draw()
                rgba = canvas.buffer_rgba()
                img = Image.frombuffer("RGBA", (rgba.shape[1], rgba.shape[0]), rgba,
                                       "raw", "RGBA", 0, 1).convert("RGB")
            finally:
                fig.set_dpi(dpi)
            # a 256-colour palette by the fast octree (a tenth of median cut's time on a
            # plot's few colours and their antialiasing) and zlib's default level: the
            # figure stage's cost is matplotlib's drawing, not the file
            # (benchmarks/figure_cost.py)
            img.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(
                path, format="PNG", compress_level=6)
    return path
