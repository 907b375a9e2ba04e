"""Design and stability results as JSON-ready dicts and readable text."""

from __future__ import annotations

from ..design import structures
from ..design.spec import Design
from ..design.stability import SET_LABELS, Stability, margins_label, margins_text, max_stable_text

__all__ = ["design_dict", "design_text", "fmt_eigs"]


def _pairs(vals):
    return [[float(z.real), float(z.imag)] for z in vals]


def design_dict(d: Design, st: Stability) -> dict:
    """The object printed by ``ude-design design --json``."""
    out = {
        "name": d.name,
        "structure": d.structure,
        "relative_degree": list(d.analysis.relative_degree),
        "sample_time": d.sample_time,
        "discretization": d.discretization,
        "discretization_default": bool(getattr(d, "default_discretization", False)),
        "observer_form": d.observer_form,
        "computation_delay": d.computation_delay,
        "realisation": d.realisation,
        "saturation": [list(p) for p in d.saturation] if d.saturation else None,
        "gains": d.gains_dict(),
        "placement": {
            "controller": {"requested": [_pairs(p) for p in d.outer_requested],
                           "achieved": [_pairs(p) for p in d.outer_achieved]},
            "observer": {"requested": [_pairs(p) for p in d.observer_requested],
                         "achieved": [_pairs(p) for p in d.observer_achieved]},
        },
    }
    eso = structures.of(d).eso_equivalent(d)
    if eso is not None:
        out["eso_equivalent"] = eso
    out.update(st.to_dict())
    out["warnings"] = list(d.analysis.warnings) + list(d.warnings) + list(st.warnings)
    return out


def fmt_eigs(vals, z_plane: bool = False) -> str:
    if not vals:
        return "(none)"
    parts = []
    for z in vals:
        if abs(z.imag) < 1e-9 * max(1.0, abs(z)):
            parts.append(f"{z.real:.6g}")
        else:
            parts.append(f"{z.real:.6g}{z.imag:+.6g}j")
    return ", ".join(parts)


def design_text(d: Design, st: Stability) -> str:
    g = d.gains_dict()
    tu = d.plant.time_unit          # [plant].time_unit: every time and rate in it
    lines = [
        f"design of {d.name}: {d.structure} ({d.realisation} UDE), T = {d.sample_time:g} {tu}, "
        f"{d.discretization}" + (f" ({d.observer_form} form)" if d.observer_form else "")
        + (f", computation delay {d.computation_delay} sample (u_k applied at k+1)"
           if d.computation_delay else "")
        + (" (the default: no [design].discretization stated)"
           if getattr(d, "default_discretization", False) else ""),
        f"  relative degree {list(d.analysis.relative_degree)}",
        f"  a_bar = {g['a_bar']}, b0 = {g['b0']}",
        f"  outer gains m = {g['m']}  (poles {[fmt_eigs(p) for p in d.outer_achieved]})",
    ]
    lines += structures.of(d).text_lines(d, g, fmt_eigs)
    lines.append(f"eigenvalues (rad/{tu}; sampled sets in the z-plane; * = the verdict rests on it):")
    width = max(len(v) for v in SET_LABELS.values()) + 2
    tp = st.true_plant_point
    for key, label in SET_LABELS.items():
        vals = getattr(st, key)
        mark = "*" if key in st.verdict_sets else " "
        extra = ""
        if "true_plant" in key and tp is not None and tp.frozen:
            extra = " (frozen at t = 0)"
        if key.startswith("discrete"):
            extra += f" (T = {d.sample_time:g} {tu})"
        if vals is None:
            lines.append(f" {mark} {(label + extra):<{width + 24}} (not defined: "
                         f"{st.not_defined.get(key, 'not computed')})")
            continue
        lines.append(f" {mark} {(label + extra):<{width + 24}} {fmt_eigs(vals)}"
                     f"  [{'stable' if st.stable[key] else 'UNSTABLE'}]")
    lines += [
        "largest stable sample time (nominal plant): " + max_stable_text(st.max_stable_sample_time, tu),
        "recommended sample time: "
        + (f"{st.recommended_sample_time:g} {tu}" if st.recommended_sample_time else "none found"),
    ]
    lines.append("margins at the plant input (nominal plant), "
                 f"{margins_label(st.margins, tu)}: {margins_text(st.margins, tu)}")
    if st.margins_continuous is not None:
        lines.append(f"  beside them, the continuous loop's: {margins_text(st.margins_continuous, tu)}")
    for c in st.checks:
        lines.append(f"check {c['name']}: {'ok' if c['passed'] else 'WARN'}: {c['message']}")
    level, reasons = st.verdict()
    lines.append(f"linear verdict: {level}")
    for r in reasons:
        lines.append(f"  - {r}")
    for n in st.notes:
        lines.append(f"note: {n}")
    for w in list(d.analysis.warnings) + list(d.warnings) + list(st.warnings):
        lines.append(f"warning: {w}")
    return "\n".join(lines)
