"""Plain-text summaries printed by the command line."""

from __future__ import annotations

__all__ = ["analysis_text"]


def _fmt_complex(z) -> str:
    return f"{z.real:.6g}" if abs(z.imag) < 1e-12 else f"{z.real:.6g}{z.imag:+.6g}j"


def analysis_text(analysis) -> str:
    """Readable summary of an :class:`~ude_design.model.analysis.Analysis`."""
    d = analysis.to_dict()
    lines = [f"plant {d['name']}: states {', '.join(d['states'])}; inputs {', '.join(d['inputs'])}; "
             f"outputs {', '.join(o['name'] + ' = ' + o['expression'] for o in d['outputs'])}"]
    lines.append(f"relative degree: {d['relative_degree']}"
                 + ("" if d["defined_at_operating_point"] else "  (not defined at the operating point)"))
    for name, a_text in zip((o["name"] for o in d["outputs"]), d["a"]):
        lines.append(f"a[{name}](x) = {a_text}")
    for name, row in zip((o["name"] for o in d["outputs"]), d["b"]):
        lines.append(f"b[{name}](x) = [{'; '.join(row)}]")
    op = ", ".join(f"{k} = {v:g}" for k, v in d["operating_point"].items())
    lines.append(f"at the operating point ({op}): b = {d['b_at_operating_point']}")
    lines.append(f"zeros of b: {d['b_zero_set']['note']}"
                 + (": " + " | ".join(d["b_zero_set"]["solutions"]) if d["b_zero_set"]["solutions"] else ""))
    zd = d["zero_dynamics"]
    verdict = {True: "minimum phase", False: "NOT minimum phase", None: "undecided"}[zd["minimum_phase"]]
    lines.append(f"zero dynamics: dimension {zd['dimension']}, {verdict} ({zd['note']})")
    for text in zd.get("coordinates", []):
        lines.append(f"  {text}")
    for text in zd.get("dynamics", []):
        lines.append(f"  {text}")
    u = d["ude_form"]
    lines.append(f"UDE form (eq. 20): a_bar = {u['a_bar']} ({u['known_linear']}), "
                 f"b0 = {u['b0']} ({u['b0_choice']})")
    for name, d_text in zip((o["name"] for o in d["outputs"]), u["d"]):
        lines.append(f"d[{name}] = {d_text}")
    for w in d["warnings"]:
        lines.append(f"warning: {w}")
    for n in d["notes"]:
        lines.append(f"note: {n}")
    return "\n".join(lines)
