"""What ``ude-design tune`` prints and writes: the tuned ``[design]`` table, the
before/after numbers, the front's figure, and a copy of the plant file with the table
edited in place (every other byte kept as written).
"""

from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path

from ..errors import OutputError, TuneError
from ..model.plantfile import resolve_plant_source, thaw

__all__ = ["result_text", "violation_text", "toml_value", "design_table_text", "edit_design_table",
           "write_plant", "front_figure"]

_NAMES = {"gain_margin_db": "gain margin", "gain_reduction_margin_db": "gain reduction margin",
          "phase_margin_deg": "phase margin", "delay_margin_samples": "delay margin",
          "min_damping": "closed-loop damping", "stable": "sampled nominal loop stability",
          "noise_gain": "noise gain", "robustness_b_ratio": "[robustness] b_ratio interval",
          "robustness_delay": "[robustness] largest delay", "simulation": "simulation",
          "cpu_load": "CPU load"}


def violation_text(key: str, v: dict) -> str:
    """``"phase margin: 17.8 against at least 30 deg (short by 12.2)"``."""
    tag = ""
    if key.startswith("true_plant_"):
        key, tag = key[len("true_plant_"):], " (true plant)"
    name = _NAMES.get(key, key) + tag
    unit = v.get("unit") or ""
    if key == "simulation":
        return f"simulation: {unit}"
    if key == "noise_gain" or key == "cpu_load":
        return (f"{name}: {v['value']:.4g}{unit} against at most {v['limit']:.4g}{unit} "
                f"(over by {v['short']:.3g})")
    if key == "robustness_b_ratio":
        lo, hi = v["limit"]
        e = v["value"]
        shown = "none around 1" if not e else \
            f"stable from {e[0] if e[0] is not None else '<1e-3'} to {e[1] if e[1] is not None else '>1e3'}"
        return f"{name} [{lo:g}, {hi:g}]: {shown} (short by {v['short']:.3g} {unit})"
    if key == "robustness_delay":
        return (f"{name}: stable up to {v['value']} samples, against {v['limit']} "
                f"(short by {v['short']:.0f} samples)")
    if key == "stable":
        return f"{name}: unstable, largest |z| = {v['value']:.6g}"
    return (f"{name}: {v['value']:.4g} against at least {v['limit']:g} {unit} "
            f"(short by {v['short']:.3g} {unit})").replace("  ", " ").replace(" )", ")")


# ---------------------------------------------------------------- TOML text
def toml_value(v) -> str:
    """``v`` as a TOML inline value (tables inline, floats always with a point or exponent)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise TuneError(f"cannot write {v!r} in a plant file")
        t = repr(v)
        return t if any(c in t for c in ".en") else t + ".0"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {toml_value(x)}" for k, x in v.items()) + " }"
    raise TuneError(f"cannot write {v!r} in a plant file")


def design_table_text(table: dict) -> str:
    """The ``[design]`` table as printed (sub-tables such as ``checks`` inline)."""
    lines = ["[design]"]
    for k, v in table.items():
        lines.append(f"{k} = {toml_value(v)}")
    return "\n".join(lines)


_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")


def _value_end(lines: list, i: int) -> int:
    """The index of the last line of the key/value that starts at line ``i`` (a value
    whose brackets open over several lines)."""
    depth, j = 0, i
    while True:
        text = re.sub(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'', '""', lines[j])
        text = text.split("#", 1)[0]
        if j == i:
            text = text.split("=", 1)[1] if "=" in text else ""
        depth += text.count("[") + text.count("{") - text.count("]") - text.count("}")
        if depth <= 0 or j == len(lines) - 1:
            return j
        j += 1


def edit_design_table(text: str, new: dict) -> str:
    """``text`` (a plant file) with its ``[design]`` keys set to ``new``'s values: a changed
    key's line replaced (its trailing comment kept), a new key added after the table's
    last key, a key ``new`` lacks removed; every other line is kept byte for byte.

    Raises
    ------
    TuneError
        When the file writes ``[design]`` in a form these edits cannot follow (dotted
        ``design.x`` keys outside the table).
    """
    old = thaw(tomllib.loads(text).get("design", {}))
    lines = text.splitlines(keepends=True)
    nl = "\r\n" if text.count("\r\n") * 2 > text.count("\n") else "\n"
    start = end = None
    for i, line in enumerate(lines):
        m = _HEADER.match(line)
        if not m:
            continue
        name = m.group(1).strip()
        if start is None and name == "design" and not line.lstrip().startswith("[["):
            start = i
        elif start is not None and end is None:
            end = i
    if start is None:
        if any(re.match(r"^\s*design\s*\.", ln) for ln in lines):
            raise TuneError("the plant file writes [design] as dotted design.* keys; write it as a "
                            "[design] table to let tune edit it")
        sub = next((i for i, ln in enumerate(lines)
                    if (m := _HEADER.match(ln)) and m.group(1).strip().startswith("design.")), None)
        block = [f"[design]{nl}"] + [f"{k} = {toml_value(v)}{nl}" for k, v in new.items()
                                     if not isinstance(v, dict) or k not in old] + [nl]
        if sub is None:
            if lines and not lines[-1].endswith(("\n", "\r")):
                lines[-1] += nl
            lines += [nl] + block[:-1]
        else:
            lines[sub:sub] = block
        return "".join(lines)
    end = len(lines) if end is None else end
    body = list(range(start + 1, end))
    keyline = re.compile(r"^(\s*)([A-Za-z0-9_\-]+)(\s*=\s*)")
    spans, last = {}, start
    i = start + 1
    while i < end:
        m = keyline.match(lines[i])
        if m:
            j = _value_end(lines, i)
            spans[m.group(2)] = (i, j, m)
            last = j
            i = j + 1
        else:
            i += 1
    del body
    sub_tables = {k for k, v in old.items() if isinstance(v, dict) and k not in spans}
    out = list(lines)
    # later spans first, so earlier indices stay valid
    edits = []
    for k, v in new.items():
        if k in sub_tables:
            if thaw(v) != old.get(k):
                raise TuneError(f"the tuned [design].{k} differs from the file's [design.{k}] table, "
                                "which tune does not rewrite")
            continue
        if k in spans:
            if old.get(k) == v:
                continue
            i, j, m = spans[k]
            tail = lines[j]
            comment = ""
            code = re.sub(r'"(?:[^"\\]|\\.)*"|\'[^\']*\'', lambda s: "x" * len(s.group(0)), tail)
            if "#" in code:
                comment = "  " + tail[code.index("#"):].rstrip("\r\n")
            edits.append((i, j, [f"{m.group(1)}{k}{m.group(3)}{toml_value(v)}{comment}{nl}"]))
        else:
            edits.append((last + 1, last, [f"{k} = {toml_value(v)}{nl}"]))
    for k in spans:
        if k not in new:
            i, j, _ = spans[k]
            edits.append((i, j, []))
    for i, j, repl in sorted(edits, key=lambda e: (e[0], e[1]), reverse=True):
        out[i:j + 1] = repl
    return "".join(out)


def write_plant(result, path, *, force: bool = False) -> Path:
    """A copy of the result's plant file with its ``[design]`` table tuned (checked by
    reading it back: the new ``[design]`` is the tuned table, every other table as before).

    Raises
    ------
    OutputError
        ``path`` exists (without ``force``) or is the plant file itself.
    """
    from ..outdir import atomic_write
    src = resolve_plant_source(result.source)
    path = Path(path)
    if path.exists() and path.resolve() == Path(src).resolve():
        raise OutputError(f"--write-plant {path}: that is the plant file itself; write a copy "
                          "under another name")
    if path.exists() and not force:
        raise OutputError(f"--write-plant {path}: the file exists; give another name or --force")
    if path.exists() and path.is_dir():
        raise OutputError(f"--write-plant {path}: a folder is in the way; give a file name")
    text = Path(src).read_text(encoding="utf-8")
    new = edit_design_table(text, result.design)
    before, after = tomllib.loads(text), tomllib.loads(new)
    want = {k: v for k, v in before.items() if k != "design"}
    got = {k: v for k, v in after.items() if k != "design"}
    if got != want or thaw(after.get("design", {})) != _merged(before.get("design", {}), result.design):
        raise TuneError(f"{src}: the edited copy does not read back as the tuned design; nothing "
                        "written")
    atomic_write(path, lambda tmp: tmp.write_text(new, encoding="utf-8", newline=""))
    return path


def _merged(old: dict, new: dict) -> dict:
    out = dict(new)
    for k, v in old.items():
        if isinstance(v, dict) and k not in out:
            out[k] = v
    return out


# ---------------------------------------------------------------- text
def _m(margins, time_unit: str = "s") -> str:
    if not margins:
        return "unstable: margins are not defined"
    g = margins.get("gain_db")
    p = margins.get("phase_deg")
    d = margins.get("delay_s")
    return (f"gain {'inf' if g is None else f'{g:.3g} dB'}, phase "
            f"{'inf' if p is None else f'{p:.3g} deg'}, delay {'inf' if d is None else f'{d:.3g} {time_unit}'}")


def _num(v, fmt=".4g") -> str:
    return "-" if v is None else ("inf" if not math.isfinite(v) else format(v, fmt))


def result_text(r) -> str:
    """The printed summary of a :class:`~ude_design.tune.tuner.TuneResult`."""
    b, a = r.before, r.after
    lines = [f"tune {r.plant}: goal {r.goal}, knobs {', '.join(r.knobs) or 'none'}; noise gain at "
             f"most {r.noise_gain_max:.4g}; {r.evaluations} candidates, {r.simulations} "
             f"simulations, {r.seconds:.1f} s"]
    lines.append("")
    lines.append(design_table_text(r.design))
    lines.append("")
    rows = [("", "before", "after"),
            ("sampled margins", _m(b["margins"], r.time_unit), _m(a["margins"], r.time_unit)),
            ("continuous margins",
             _m(b["margins_continuous"], r.time_unit) if b["margins_continuous"] else "-",
             _m(a["margins_continuous"], r.time_unit) if a["margins_continuous"] else "-"),
            ("noise gain (sampled)", _num(b["noise_gain"]), _num(a["noise_gain"])),
            ("tracking (max |e| after the transient)", _num(b["tracking"]), _num(a["tracking"])),
            ("linear verdict", b["linear_verdict"], a["linear_verdict"])]
    for name in (a.get("cases") or {}):
        rows.append((f"  case {name}", _num(b["cases"].get(name)), _num(a["cases"].get(name))))
    if a.get("cpu") or b.get("cpu"):
        rows.append(("CPU load (%)", _num((b.get("cpu") or {}).get("cpu_load_percent"), ".3g"),
                     _num((a.get("cpu") or {}).get("cpu_load_percent"), ".3g")))
    w0 = max(len(x[0]) for x in rows)
    w1 = max(len(x[1]) for x in rows)
    for x in rows:
        lines.append(f"{x[0]:<{w0}}  {x[1]:<{w1}}  {x[2]}")
    lines.append("")
    if r.feasible:
        lines.append("result: every constraint holds in the full check (design, stability, C, "
                     "simulation)")
    else:
        lines.append("result: no candidate of the search space meets every constraint; the least "
                     "bad one misses:")
        lines += [f"  - {t}" for t in r.binding]
    for n in r.notes:
        lines.append(f"note: {n}")
    lines.append(f"front ({len(r.front)} designs, tracking against noise gain):")
    for f in r.front:
        lines.append(f"  noise gain {f['noise_gain']:.4g}, tracking {f['tracking']:.4g}, "
                     + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                 for k, v in f["knobs"].items()))
    return "\n".join(lines)


# ---------------------------------------------------------------- figure
def _scale(axis, set_scale, values) -> None:
    """Log scale with plain-text tick labels (the figures' text is inert: no mathtext)
    over a decade or more, else linear."""
    import matplotlib.ticker as mt
    vals = [v for v in values if v and v > 0 and math.isfinite(v)]
    if vals and max(vals) / min(vals) >= 10:
        set_scale("log")
        axis.set_major_locator(mt.LogLocator(subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(mt.FuncFormatter(lambda v, _: f"{v:.3g}"))
        axis.set_minor_formatter(mt.NullFormatter())
    else:
        axis.set_major_formatter(mt.ScalarFormatter(useMathText=False))


def front_figure(r, path) -> Path:
    """Tracking against noise gain of every simulated candidate (colour: sampled phase
    margin), the front joined, the starting and the chosen design marked."""
    from ..report.style import figure_style, new_figure, plain_log_ticks, save_figure
    with figure_style():
        fig = new_figure(3.6)
        ax = fig.add_subplot(1, 1, 1)
        pts = [p for p in r.points if p[0] is not None and p[1] is not None
               and math.isfinite(p[0])]
        if pts:
            x = [p[1] for p in pts]
            y = [p[0] for p in pts]
            c = [p[2] if p[2] is not None else 90.0 for p in pts]
            sc = ax.scatter(x, y, c=c, cmap="viridis", s=[22 if p[3] else 10 for p in pts],
                            marker="o", edgecolors="none")
            cb = fig.colorbar(sc, ax=ax)
            cb.set_label("sampled phase margin (deg)")
        if r.front:
            fx = [f["noise_gain"] for f in r.front]
            fy = [f["tracking"] for f in r.front]
            ax.plot(fx, fy, "-", color="0.3", linewidth=0.9, label="front")
        for res, mk, lab in ((r.before, "s", "start"), (r.after, "*", "chosen")):
            if res.get("noise_gain") is not None and res.get("tracking") is not None \
                    and math.isfinite(res["tracking"]):
                ax.plot([res["noise_gain"]], [res["tracking"]], mk, color="tab:red",
                        markersize=9 if mk == "*" else 6, label=lab, markerfacecolor="none"
                        if mk == "s" else "tab:red")
        ax.axvline(r.noise_gain_max, color="0.5", linestyle=":", linewidth=0.8,
                   label="noise gain limit")
        ends = [x for x in (r.before, r.after) if x.get("noise_gain") and x.get("tracking")]
        _scale(ax.xaxis, ax.set_xscale, [p[1] for p in r.points if p[1]] + [r.noise_gain_max]
               + [x["noise_gain"] for x in ends])
        _scale(ax.yaxis, ax.set_yscale, [p[0] for p in r.points if p[0] and math.isfinite(p[0])]
               + [x["tracking"] for x in ends if math.isfinite(x["tracking"])])
        ax.set_xlabel("noise gain of the sampled loop")
        ax.set_ylabel("tracking: max |e| after the transient")
        ax.set_title(f"{r.plant}: tune front (goal {r.goal})")
        ax.legend(loc="best")
        plain_log_ticks(fig)
        fig.tight_layout()
    return save_figure(fig, path)
