"""Every figure of one design: pole maps and the loop at each plant input.

Written by ``ude-design design --plot DIR``, by ``run`` and by ``report``::

    <stem>_poles.<fmt>          s-plane (ude_design.report.polemap.pole_map)
    <stem>_zplane.<fmt>         z-plane of the sampled loop (polemap.z_plane_map)
    <stem>_loop_<input>.<fmt>   Bode, Nyquist, sensitivity (frequency.loop_figures)
"""

from __future__ import annotations

from pathlib import Path

from typing import TYPE_CHECKING

from .frequency import loop_figures
from .polemap import pole_map, z_plane_map
from .style import check_format

if TYPE_CHECKING:
    from ..design.spec import Design
    from ..design.stability import Stability

__all__ = ["design_figures"]


def design_figures(design: Design, stability: Stability, out_dir: str | Path, *,
                   stem: str | None = None, fmt: str = "png") -> list:
    """Write the pole maps and loop figures of ``design`` into ``out_dir``.

    Parameters
    ----------
    design : Design
    stability : Stability
        :func:`ude_design.design.stability.analyze_stability` of ``design``.
    out_dir : str or Path
        Created when missing.
    stem : str, optional
        File-name prefix (default: the plant name).
    fmt : {"png", "svg"}

    Returns
    -------
    list of Path
        In the order of the module docstring.

    Raises
    ------
    ValueError
        An unknown ``fmt``.
    """
    check_format(fmt)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = stem or design.name
    paths = [pole_map(design, stability, out / f"{stem}_poles.{fmt}"),
             z_plane_map(design, stability, out / f"{stem}_zplane.{fmt}")]
    paths += loop_figures(design, stability, out, stem=stem, fmt=fmt)
    return paths
