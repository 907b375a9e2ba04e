"""The embedded C library of one design (contract: docs/c-api.md).

:func:`generate_library` returns the files as text (deterministic: the same
design gives byte-identical files on every run and machine with the pinned
package versions recorded in the manifest); :func:`write_library` writes them.
"""

from __future__ import annotations

import copy
import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING

import sympy as sp

from .. import __version__
from .cemit import emit_function, finite_helper, headroom, literal
from ..design import structures
from ..design.controller import output_unit
from ..errors import CodegenError, require
from ..inert import c_text, check_c_file
from ..jsonout import dumps
from .buildfiles import cmake_fragment, example_main
from .graph import ControllerGraph, build_graph
from .refgen import reference_files

if TYPE_CHECKING:
    from ..design.spec import Design

__all__ = ["CLibrary", "ReadOnly", "generate_library", "write_library", "PRECISIONS",
           "RESTART_AT", "shaping_versions"]

PRECISIONS = ("float", "double")
#: Default of ``<NAME>_RESTART_AT``: consecutive samples with non-finite computed
#: values after which the controller restarts from the measurement (docs/c-api.md).
RESTART_AT = 10
_SHAPING = ("casadi", "sympy", "mpmath")


def shaping_versions() -> dict:
    """Versions of the packages whose behaviour shapes the generated text."""
    out = {}
    for pkg in _SHAPING:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "unknown"
    return out


class ReadOnly(Mapping):
    """A read-only copy of a mapping (``CLibrary.files`` and ``.manifest``): the files of
    a library cannot be changed in place and then be written with the old content hash.
    Picklable and copyable, unlike ``types.MappingProxyType``."""

    __slots__ = ("_data",)

    def __init__(self, data=()):
        self._data = dict(data)

    def __getitem__(self, key):
        return self._data[key]

    def __iter__(self):
        return iter(self._data)

    def __len__(self):
        return len(self._data)

    def __repr__(self):
        return f"ReadOnly({self._data!r})"

    def __reduce__(self):
        return (ReadOnly, (self._data,))

    def __setitem__(self, key, value):
        raise CodegenError(f"a generated library is read-only (setting {key!r}): generate it "
                           "again from a changed design instead")

    def __delitem__(self, key):
        raise CodegenError(f"a generated library is read-only (deleting {key!r})")


@dataclass(frozen=True)
class CLibrary:
    """Generated files (name -> text) and the manifest facts, both read-only.

    ``files`` and ``manifest`` are kept as read-only copies of what is given (a change
    made to the caller's dicts afterwards does not reach the library);
    :func:`write_library` also checks that the header and source still hash to the
    manifest's ``content_hash``.
    """

    name: str
    precision: str
    files: Mapping
    manifest: Mapping

    def __post_init__(self):
        for key in ("files", "manifest"):
            v = getattr(self, key)
            if not isinstance(v, Mapping):
                raise CodegenError(f"CLibrary: {key} must be a mapping, got {type(v).__name__}")
            object.__setattr__(self, key, ReadOnly(copy.deepcopy(dict(v))))

    @property
    def header(self) -> str:
        return self.files[f"{self.name}.h"]

    @property
    def source(self) -> str:
        return self.files[f"{self.name}.c"]


def _c_comment(line: str) -> str:
    """One line of a block comment, inert whatever labels it carries (:func:`ude_design.inert.c_text`)."""
    return c_text(line)


def _facts(design, graph: ControllerGraph, precision: str) -> dict:
    plant = design.plant
    c = design.controller
    units = dict(plant.units)
    desc = dict(plant.descriptions)

    def u_doc(sym):
        s = str(sym)
        return s + (f", {desc[s]}" if s in desc else "") + (f" ({units[s]})" if s in units else "")

    lams = list(design.analysis.relative_degree)
    ref_off, off = {}, 0
    for name, lam in zip(plant.output_names, lams):
        ref_off[name] = off
        off += lam + 1
    return {
        "name": plant.name,
        "precision": precision,
        "structure": design.structure,
        "realisation": design.realisation,
        "discretization": design.discretization,
        # only where there is one (the paper's libraries keep their manifests)
        **({"computation_delay": int(design.computation_delay)}
           if design.computation_delay else {}),
        "sample_time": design.sample_time,
        "relative_degree": lams,
        "outputs": [str(o) for o in plant.output_names],
        "inputs": [str(u) for u in plant.inputs],
        "states": [str(x) for x in plant.states],
        "ny": graph.ny, "nu": graph.nu, "nmeas": graph.nmeas, "nref": graph.nref,
        "nstate": graph.nstate,
        "ref_offsets": ref_off,
        "meas": list(c.meas_doc),
        "ref": list(c.ref_doc),
        "state": list(c.state_doc),
        "u": [u_doc(u) for u in plant.inputs],
        "d_hat": [f"estimate of the lumped uncertainty d of {n} (eq. 20)"
                  + (f" ({output_unit(plant, i, lams[i])})" if output_unit(plant, i, lams[i]) else "")
                  for i, n in enumerate(plant.output_names)],
        "gains": design.gains_dict(),
        "saturation": [list(p) for p in design.saturation] if design.saturation else None,
        "singular_threshold": c.singular_threshold if c.singular is not None else None,
        "uses_meas_last": bool(c.uses_meas_last),
        "restart_at": RESTART_AT,
        "uses_ref_last": bool(c.uses_ref_in_update),
        "meas_fallback": structures.of(design).meas_fallback,
        "init_bumpless": graph.bumpless is not None,
        "plant": {
            "dynamics": {str(x): sp.sstr(e) for x, e in zip(plant.states, plant.dynamics)},
            "outputs": [sp.sstr(o) for o in plant.outputs],
            "nominal": {str(k): float(v) for k, v in dict(plant.nominal).items()},
            "operating_point": {str(x): float(v) for x, v in zip(plant.states, plant.operating_point)},
        },
        "toolkit": f"ude-design {__version__}",
        "versions": shaping_versions(),
    }


def generate_library(design: Design, precision: str = "double",
                     graph: ControllerGraph | None = None) -> CLibrary:
    """The library files of ``design`` in ``precision`` (contract: docs/c-api.md).

    Parameters
    ----------
    design : Design
        The controller design (:func:`ude_design.design.spec.design`).
    precision : {'double', 'float'}
        The C real type.
    graph : ControllerGraph, optional
        The CasADi kernels, when already built (:func:`~ude_design.codegen.graph.build_graph`).

    Returns
    -------
    CLibrary
        The files (header, source, manifest, Makefile and CMake fragments, example,
        setpoint filter header and source) as text.

    Raises
    ------
    CodegenError
        ``precision`` is not float or double, or a constant of the design does not
        fit ``precision`` (not finite there, underflows, or beyond the headroom of
        :func:`~ude_design.codegen.cemit.headroom`); the message names the value.
    """
    from ..design.spec import Design
    require(design, Design, "design", CodegenError, "Design (from ude_design.design.design)")
    if precision not in PRECISIONS:
        raise CodegenError(f"precision {precision!r} is not one of float, double")
    # the sample time first, so that an out-of-range T is named as such
    literal(design.sample_time, precision, "the sample time (s)", limit=headroom(precision))
    graph = graph or build_graph(design)
    facts = _facts(design, graph, precision)
    src_body = _source(design, graph, precision, facts)
    hdr_body = _header(design, graph, precision, facts)
    facts["content_hash"] = _content_hash(hdr_body, src_body)
    name = facts["name"]
    hdr = hdr_body.replace("@HASH@", facts["content_hash"])
    src = src_body.replace("@HASH@", facts["content_hash"])
    ref_files, facts["reference_filter"] = reference_files(design, precision, facts["toolkit"])
    files = {
        f"{name}.h": hdr,
        f"{name}.c": src,
        "manifest.json": dumps("manifest", facts, sort_keys=True),
        f"{name}.mk": _makefile(name, precision),
        f"{name}.cmake": cmake_fragment(name, precision),
        "example_main.c": example_main(design, name, precision),
        **ref_files,
    }
    for fname, text in files.items():
        if not fname.endswith(".json"):
            check_c_file(fname, text)
    return CLibrary(name=name, precision=precision, files=files, manifest=facts)


def write_library(lib: CLibrary, directory: str | Path, *, force: bool = False) -> list[Path]:
    """Write the files of ``lib`` into ``directory`` (created when missing).

    Refuses to overwrite files that do not belong to a library of the same name
    (a ``manifest.json`` naming it), unless ``force``; each file is written under a
    temporary name and renamed. The command line writes whole folders atomically
    with :func:`ude_design.outdir.output_folder` around this call.

    Parameters
    ----------
    lib : CLibrary
        From :func:`generate_library`.
    directory : str or pathlib.Path
        The library folder.
    force : bool, default False
        Overwrite files of the same names that are not this library's.

    Returns
    -------
    list of pathlib.Path
        The files written, sorted by name.

    Raises
    ------
    CodegenError
        For a wrong ``lib`` or ``directory``, a ``directory`` that is a file, or files
        of another library in it (without ``force``).
    """
    require(lib, CLibrary, "lib", CodegenError, "CLibrary (from generate_library)")
    require(directory, (str, Path), "directory", CodegenError, "path")
    _check_content_hash(lib)
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise CodegenError(f"{d} exists and is not a directory")
    if d.exists() and not force:
        manifest = d / "manifest.json"
        ours = False
        if manifest.exists():
            try:
                ours = json.loads(manifest.read_text()).get("name") == lib.name
            except (ValueError, OSError):
                ours = False
        clash = sorted(p.name for p in d.iterdir() if p.name in lib.files)
        if clash and not ours:
            raise CodegenError(f"{d} holds files that are not a {lib.name} library "
                               f"({', '.join(clash)}); choose another directory")
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for fname in sorted(lib.files):
        path = d / fname
        tmp = d / f".{fname}.tmp"
        tmp.write_text(lib.files[fname])
        tmp.replace(path)
        written.append(path)
    return written


def _content_hash(hdr_body: str, src_body: str) -> str:
    """``sha256:...`` of the header and source with ``@HASH@`` where the hash goes."""
    return "sha256:" + hashlib.sha256((hdr_body + "\0" + src_body).encode()).hexdigest()


def _check_content_hash(lib: CLibrary) -> None:
    """Refuse a library whose header or source no longer hash to its manifest's
    ``content_hash`` (files changed after :func:`generate_library`)."""
    hdr, src = lib.files.get(f"{lib.name}.h"), lib.files.get(f"{lib.name}.c")
    try:
        recorded = json.loads(lib.files["manifest.json"])["content_hash"]
    except (KeyError, TypeError, ValueError):
        recorded = None
    ok = isinstance(hdr, str) and isinstance(src, str) and isinstance(recorded, str) \
        and recorded == lib.manifest.get("content_hash")
    if ok and isinstance(hdr, str) and isinstance(src, str):
        key = str(recorded)
        bodies = (hdr.replace(key, "@HASH@"), src.replace(key, "@HASH@"))
        ok = _content_hash(*bodies) == recorded
    if not ok:
        raise CodegenError(f"the {lib.name} library's header and source do not match the content "
                           "hash its manifest records (changed after generate_library?); "
                           "generate it again instead of editing its files")


# ------------------------------------------------------------------ header
def _header(design, graph, precision, f) -> str:
    name, NAME = f["name"], f["name"].upper()
    real = "float" if precision == "float" else "double"
    T = literal(design.sample_time, precision, "the sample time")
    lines = [
        "/*",
        f" * {name}.h: {f['structure']} controller for the plant '{name}'",
        f" * generated by {f['toolkit']}; do not edit (regenerate with",
        f" * `ude-design generate PLANT -o DIR --precision {precision}`, PLANT the",
        " * plant file or built-in name, with the options of the design below).",
        " * content hash: @HASH@",
        " * packages: " + ", ".join(f"{k} {v}" for k, v in f["versions"].items()),
        " *",
        " * Plant (nominal model used for the design):",
    ]
    for x, e in f["plant"]["dynamics"].items():
        lines.append(_c_comment(f" *   d{x}/dt = {e}"))
    lines.append(_c_comment(f" *   y = {', '.join(f['plant']['outputs'])}"))
    lines.append(_c_comment(" *   nominal: " + ", ".join(f"{k} = {v:g}" for k, v in f["plant"]["nominal"].items())))
    g = f["gains"]
    lines += [
        " *",
        f" * Design: {f['structure']}, UDE realisation '{f['realisation']}', "
        f"{f['discretization']} at T = {design.sample_time:g} {design.plant.time_unit}",
        f" *   relative degree {f['relative_degree']}, a_bar = {g['a_bar']}, b0 = {g['b0']}",
        f" *   outer gains m = {g['m']} (eq. 6)",
    ]
    lines += structures.of(design).header_lines(design, g)
    if f.get("computation_delay") and design.discretization == "exact":
        lines += [" *   computation delay of 1 sample: the u of output() is written at the next",
                  " *   tick; pass that u to update() (the state holds it: the input over the",
                  " *   next sample); write 0 at the first tick after init, u_applied after",
                  " *   init_bumpless"]
    elif f.get("computation_delay"):
        lines += [" *   computation delay of 1 sample, analysed: this emulated controller does not",
                  " *   compensate it; pass update() the u of output(), written at the next tick"]
    if f["saturation"]:
        lines.append(f" *   saturation of u: {f['saturation']} (applied inside output/step)")
    lines += [
        " *",
        " * Arrays:",
    ]
    for i, t in enumerate(f["meas"]):
        lines.append(_c_comment(f" *   meas[{i}]  = {t}"))
    for i, t in enumerate(f["ref"]):
        lines.append(_c_comment(f" *   ref[{i}]   = {t}"))
    for i, t in enumerate(f["u"]):
        lines.append(_c_comment(f" *   u[{i}]     = {t}"))
    for i, t in enumerate(f["d_hat"]):
        lines.append(_c_comment(f" *   d_hat[{i}] = {t}"))
    for i, t in enumerate(f["state"]):
        lines.append(_c_comment(f" *   x[{i}]     = {t}"))
    lines += [
        " *",
        " * Calling: at every sample, u = output(meas, ref) then update(meas, ref, u_applied),",
        " * or step() for both. init() starts the controller at the first measurement:",
        f" * {structures.of(design).init_text}",
        " *",
        " * Faults (return codes are bit flags, OR-ed). u is always finite; on any code but OK",
        " * it is the held control u_last (before the first: 0 after init, u_applied after",
        " * init_bumpless) and d_hat the last good estimate.",
        " *   ERR_MEAS, ERR_REF: an entry of meas or ref is not finite. The state still",
        " *   advances one sample with the held input, so the estimator keeps time: without",
        f" *   the output-error correction when the measurement is the bad one ({f['meas_fallback']}",
        " *   is used), with the last good reference when the reference is the bad one.",
        " *   ERR_NUMERIC: a computed u, d_hat or next state would not be finite (or",
        " *   u_applied is not finite): nothing is committed; step then commits nothing.",
        " *   ERR_SINGULAR (iol, iol_ude): |det B(x)| below the threshold; u is held.",
        " *   faults: every update or step that returns anything but OK adds 1, one that",
        " *   returns OK adds nothing (output has no side effects and counts nothing).",
        " * Recovery without a host call: numeric_run counts consecutive samples whose",
        f" *   computed values were not finite. When it reaches {NAME}_RESTART_AT (default",
        f" *   {f['restart_at']}; build the library with -D{NAME}_RESTART_AT=N to change it),",
        " *   that sample, if its meas is finite, restarts the controller exactly as init(meas) does",
        " *   (faults kept) and returns ERR_NUMERIC | RESTARTED with u = 0, d_hat = 0. A state",
        " *   that overflows (after an absurd measurement, say) therefore never latches: with",
        f" *   finite inputs the controller is restarted within {NAME}_RESTART_AT samples (once",
        " *   init(meas) itself is finite; until then it tries again at every sample).",
        " * A finite but absurd measurement (1e305, a sensor glitch) is used as it is: there is",
        " *   no plausibility check (the library does not know the sensor's range; check it",
        " *   before calling). The estimates and u follow it as the equations say (saturation,",
        " *   where the design has it, limits u). If the values computed from it overflow,",
        " *   the sample is ERR_NUMERIC and the recovery above applies: a burst longer than",
        f" *   {NAME}_RESTART_AT restarts the controller from the absurd value, and once the",
        " *   measurement is sane again the state that overflows is restarted from it.",
        " * Build with -ffp-contract=off (gcc's default under -std=c99): the verification",
        " *   (host and target) assumes no fused multiply-add contraction.",
        " */",
        f"#ifndef {NAME}_H",
        f"#define {NAME}_H",
        "",
        "#ifdef __FAST_MATH__",
        f"#error \"{name}: -ffast-math removes the finiteness checks; build without it\"",
        "#endif",
        "",
        "#ifdef __cplusplus",
        "extern \"C\" {",
        "#endif",
        "",
        f"typedef {real} {name}_real;",
        "",
        f"#define {NAME}_NY     {f['ny']}  /* outputs y */",
        f"#define {NAME}_NU     {f['nu']}  /* inputs u */",
        f"#define {NAME}_NMEAS  {f['nmeas']}  /* entries of meas[] */",
        f"#define {NAME}_NREF   {f['nref']}  /* entries of ref[] */",
        f"#define {NAME}_NSTATE {f['nstate']}  /* entries of the controller state x[] */",
        f"#define {NAME}_DT     {T}  /* sample time ({design.plant.time_unit}) */",
    ]
    if design.plant.time_unit != "s":
        # the plant's time unit is not the timer's: the period a timer is set to, in seconds
        T_s = literal(design.plant.seconds(design.sample_time), precision, "the sample time in seconds")
        lines.append(f"#define {NAME}_DT_SECONDS {T_s}  /* sample time (s): the timer's period */")
    for out, off in f["ref_offsets"].items():
        cname = "".join(ch if ch.isalnum() else "_" for ch in out).upper()
        lines.append(f"#define {NAME}_REF_{cname} {off}  /* offset of r, r', ... of {out} in ref[] */")
    lines += [
        "",
        f"#define {NAME}_OK           0  /* all good */",
        f"#define {NAME}_ERR_MEAS     1  /* an entry of meas is not finite */",
        f"#define {NAME}_ERR_REF      2  /* an entry of ref is not finite */",
        f"#define {NAME}_ERR_NUMERIC  4  /* a computed u, d_hat or next state (or u_applied) is not finite */",
        f"#define {NAME}_ERR_SINGULAR 8  /* iol, iol_ude: det B(x) near zero */",
        f"#define {NAME}_RESTARTED    16 /* with ERR_NUMERIC: the state was restarted from meas */",
        f"#define {NAME}_CLAMPED      32 /* init_bumpless: u_applied was outside the saturation limits */",
        "",
        f"#define {NAME}_HAS_INIT_BUMPLESS {1 if graph.bumpless is not None else 0}"
        "  /* 1: init_bumpless is defined, 0: not (see below) */",
        "",
        f"#ifndef {NAME}_RESTART_AT",
        f"#define {NAME}_RESTART_AT {f['restart_at']}  /* consecutive numeric faults before a restart */",
        "#endif",
        f"#if {NAME}_RESTART_AT < 1",
        f"#error \"{NAME}_RESTART_AT must be at least 1\"",
        "#endif",
        "",
        "typedef struct {",
    ]
    if f["nstate"]:
        lines.append(f"    {name}_real x[{NAME}_NSTATE];          /* controller state (see above) */")
    lines.append(f"    {name}_real u_last[{NAME}_NU];         /* last applied control (see Faults) */")
    lines.append(f"    {name}_real d_hat_last[{NAME}_NY];     /* last good estimate of d */")
    if f["uses_meas_last"]:
        lines.append(f"    {name}_real meas_last[{NAME}_NMEAS];   /* last good measurement */")
    if f["uses_ref_last"]:
        lines.append(f"    {name}_real ref_last[{NAME}_NREF];     /* last good reference */")
    lines += [
        "    unsigned long faults;                 /* samples with a fault (any ERR bit) */",
        "    unsigned long numeric_run;            /* consecutive samples with non-finite computed values */",
        f"}} {name}_state;",
        "",
        "/* Start (or restart); *s untouched unless OK (ERR_MEAS: meas0 not finite). */",
        f"int {name}_init({name}_state *s, const {name}_real meas0[]);",
        *_bumpless_declaration(name, graph),
        "/* The control for this sample, no side effects; d_hat may be NULL. */",
        f"int {name}_output(const {name}_state *s, const {name}_real meas[], const {name}_real ref[],",
        f"                  {name}_real u[], {name}_real d_hat[]);",
        "/* Advance one sample with the input actually applied. */",
        f"int {name}_update({name}_state *s, const {name}_real meas[], const {name}_real ref[],",
        f"                  const {name}_real u_applied[]);",
        "/* output, then update with the u it returned; d_hat may be NULL. */",
        f"int {name}_step({name}_state *s, const {name}_real meas[], const {name}_real ref[],",
        f"                {name}_real u[], {name}_real d_hat[]);",
        "",
        "#ifdef __cplusplus",
        "}",
        "#endif",
        "",
        f"#endif /* {NAME}_H */",
        "",
    ]
    return "\n".join(lines)


# ------------------------------------------------------------------ source
def _source(design, graph: ControllerGraph, precision: str, f) -> str:
    name, NAME = f["name"], f["name"].upper()
    R = f"{name}_real"
    ns, nm, nr, nu, ny = f["nstate"], f["nmeas"], f["nref"], f["nu"], f["ny"]
    sizes = {"NMEAS": nm, "NREF": nr, "NU": nu, "NY": ny, "NSTATE": ns}
    Z = literal(0.0, precision)
    structure = structures.of(design)

    def each(indent: str, key: str, stmt: str) -> list:
        """``stmt`` (written with ``[i]``) for every entry of a ``<NAME>_<key>`` array:
        one statement per entry up to :data:`_UNROLL` entries, a loop beyond (at ``-Os``
        gcc does not unroll the loop, and its overhead costs more than the copies)."""
        if sizes[key] <= _UNROLL:
            return [indent + stmt.replace("[i]", f"[{k}]") for k in range(sizes[key])]
        return [f"{indent}for (i = 0; i < {NAME}_{key}; ++i) {{", f"{indent}    {stmt}", f"{indent}}}"]
    used: set = set()

    def fin(arr: str, key: str) -> str:
        """The finiteness check of the ``<NAME>_<key>`` array ``arr``: a macro written out
        for up to :data:`_UNROLL` entries, a helper beyond (see :func:`_finite_macros`)."""
        n = sizes[key]
        if n == 0:
            return "1"
        used.add(n)
        return f"{NAME}_FINITE{n}({arr})"
    xin = [f"s->x[{i}]" for i in range(ns)]
    min_ = [f"meas[{i}]" for i in range(nm)]
    rin = [f"ref[{i}]" for i in range(nr)]
    singular = design.controller.singular is not None
    thresh = (literal(design.controller.singular_threshold, precision, "the singularity threshold")
              if singular else None)
    fab = "fabsf" if precision == "float" else "fabs"
    sat = design.saturation
    # d_hat needs its own finiteness check unless every entry is a controller state
    # entry (the state is finite by construction: it is only ever committed finite)
    states = set(design.controller.s)
    dh_fin = ("" if all(getattr(e, "is_Symbol", False) and e in states for e in graph.step.d_hat)
              else f" && {fin('dh', 'NY')}")
    out = [
        f"/* {name}.c: generated by {f['toolkit']}; see {name}.h. content hash: @HASH@ */",
        "#include <math.h>",
        "#include <stddef.h>",
        "",
        f"#include \"{name}.h\"",
        "",
        "@FINITE@",
        "",
    ]

    input_check = [
        f"    int rc = ({fin('meas', 'NMEAS')} ? {NAME}_OK : {NAME}_ERR_MEAS)",
        f"           | ({fin('ref', 'NREF')} ? {NAME}_OK : {NAME}_ERR_REF);"]

    def block(fn, ins, outs, prefix, indent="    "):
        return [indent + ln for ln in emit_function(fn, ins, outs, precision, prefix)]

    def m_eff_lines(indent):
        """Replace a bad measurement (observer: its prediction; else the last good one)."""
        lines = [f"{indent}const {R} *m = meas;"]
        if structure.observer:
            lines.append(f"{indent}{R} m_eff[{NAME}_NMEAS];")
            lines.append(f"{indent}if (rc & {NAME}_ERR_MEAS) {{")
            for i, _ in enumerate(design.analysis.relative_degree):
                off = structure.estimate_index(design, i, 0)
                lines.append(f"{indent}    m_eff[{i}] = s->x[{off}];  /* y = y_hat: no correction */")
            lines.append(f"{indent}    m = m_eff;")
            lines.append(f"{indent}}}")
        elif f["uses_meas_last"]:
            lines.append(f"{indent}if (rc & {NAME}_ERR_MEAS) {{")
            lines.append(f"{indent}    m = s->meas_last;")
            lines.append(f"{indent}}}")
        else:
            lines.append(f"{indent}(void)m;")
        if f["uses_ref_last"]:
            lines.append(f"{indent}const {R} *r = (rc & {NAME}_ERR_REF) ? s->ref_last : ref;")
        else:
            lines.append(f"{indent}const {R} *r = ref;")
        lines.append(f"{indent}(void)r;")
        return lines

    def predicted(indent, ua, dh, p_upd, p_pred):
        """The update with a bad measurement through the observer's own prediction
        (``predict``: discretised without correction), else the ``update`` kernel."""
        lines = [f"{indent}const {R} *r = (rc & {NAME}_ERR_REF) ? s->ref_last : ref;"
                 if f["uses_ref_last"] else f"{indent}const {R} *r = ref;", f"{indent}(void)r;",
                 f"{indent}if (rc & {NAME}_ERR_MEAS) {{",
                 f"{indent}    /* y = y_hat: the observer's prediction, no correction */"]
        lines += block(graph.predict, [xin, [f"r[{i}]" for i in range(nr)], [f"{ua}[{i}]" for i in range(nu)]],
                       [[f"xn[{i}]" for i in range(ns)], [f"{dh}[{i}]" for i in range(ny)]], p_pred,
                       indent + "    ")
        lines += [f"{indent}}} else {{"]
        lines += block(graph.update, [xin, min_, [f"r[{i}]" for i in range(nr)], [f"{ua}[{i}]" for i in range(nu)]],
                       [[f"xn[{i}]" for i in range(ns)], [f"{dh}[{i}]" for i in range(ny)]], p_upd,
                       indent + "    ")
        lines += [f"{indent}}}"]
        return lines

    def guarded_update(indent, ua, dh, p_upd, p_pred):
        """``xn`` and ``dh`` of a sample whose measurement or reference may be bad: the
        replacements of :func:`m_eff_lines` into ``update``, or with an observer under
        tustin/zoh/rk4 the ``predict`` kernel on a bad measurement (:func:`predicted`)."""
        if graph.predict is not None:
            return predicted(indent, ua, dh, p_upd, p_pred)
        return m_eff_lines(indent) + block(
            graph.update, [xin, [f"m[{i}]" for i in range(nm)], [f"r[{i}]" for i in range(nr)],
                           [f"{ua}[{i}]" for i in range(nu)]],
            [[f"xn[{i}]" for i in range(ns)], [f"{dh}[{i}]" for i in range(ny)]], p_upd, indent)

    def saturate(indent, arr):
        if not sat:
            return []
        lines = []
        for i, (lo, hi) in enumerate(sat):
            L_ = literal(lo, precision, f"the lower saturation limit of u[{i}]")
            H_ = literal(hi, precision, f"the upper saturation limit of u[{i}]")
            lines.append(f"{indent}{arr}[{i}] = {arr}[{i}] < {L_} ? {L_} : "
                         f"({arr}[{i}] > {H_} ? {H_} : {arr}[{i}]);")
        return lines

    # ---- init, the numeric fault (restart), output, advance (update's work), update, step
    out += [f"int {name}_init({name}_state *s, const {R} meas0[])", "{"]
    out.append("    int i;")
    if ns:
        out.append(f"    {R} x0[{NAME}_NSTATE];")
    out += [f"    if (!{fin('meas0', 'NMEAS')}) {{", f"        return {NAME}_ERR_MEAS;", "    }"]
    if ns:
        out += block(graph.init, [[f"meas0[{i}]" for i in range(nm)]], [[f"x0[{i}]" for i in range(ns)]], "i")
        out += [f"    if (!{fin('x0', 'NSTATE')}) {{", f"        return {NAME}_ERR_NUMERIC;", "    }"]
        out += each("    ", "NSTATE", "s->x[i] = x0[i];")
    out += each("    ", "NU", f"s->u_last[i] = {Z};")
    out += each("    ", "NY", f"s->d_hat_last[i] = {Z};")
    if f["uses_meas_last"]:
        out += each("    ", "NMEAS", "s->meas_last[i] = meas0[i];")
    if f["uses_ref_last"]:
        out += each("    ", "NREF", f"s->ref_last[i] = {Z};")
    out += ["    s->faults = 0UL;", "    s->numeric_run = 0UL;", f"    return {NAME}_OK;", "}", ""]
    if graph.bumpless is not None:
        out += _bumpless_source(design, graph, precision, f, each, fin, block)
    out += ["/* A sample that committed nothing because a computed value was not finite:",
            f" * count it; after {NAME}_RESTART_AT in a row, restart as init(meas), faults kept. */",
            f"static int {name}_num_fault({name}_state *s, const {R} meas[], int rc)", "{",
            "    const unsigned long faults = s->faults + 1UL;",
            "    s->numeric_run += 1UL;",
            f"    if (s->numeric_run >= (unsigned long)({NAME}_RESTART_AT) && !(rc & {NAME}_ERR_MEAS)",
            f"        && {name}_init(s, meas) == {NAME}_OK) {{",
            f"        rc |= {NAME}_RESTARTED;", "    }",
            "    s->faults = faults;",
            f"    return rc | {NAME}_ERR_NUMERIC;", "}", ""]

    # ---- output
    out += [f"int {name}_output(const {name}_state *s, const {R} meas[], const {R} ref[],",
            f"                  {R} u[], {R} d_hat[])", "{", "    int i;",
            *input_check,
            f"    if (rc == {NAME}_OK) {{",
            f"        {R} uc[{NAME}_NU], dh[{NAME}_NY], det;"]
    out += block(graph.output, [xin, min_, rin], [[f"uc[{i}]" for i in range(nu)],
                                                  [f"dh[{i}]" for i in range(ny)], ["det"]], "o", "        ")
    if singular:
        out += [f"        if (!({fab}(det) >= {thresh})) {{", f"            rc = {NAME}_ERR_SINGULAR;", "        } else"]
    else:
        out += ["        (void)det;"]
    # u and d_hat are separate expression trees: a finite u does not imply a finite d_hat
    # (with filter order 2, d_hat = 2/tau z1 + 1/tau^2 z2 can overflow where u does not)
    out += [f"        if ({fin('uc', 'NU')}{dh_fin}) {{"]
    out += saturate("            ", "uc")
    out += [*each("            ", "NU", "u[i] = uc[i];"),
            "            if (d_hat != NULL) {",
            *each("                ", "NY", "d_hat[i] = dh[i];"),
            "            }", f"            return {NAME}_OK;", "        } else {",
            f"            rc = {NAME}_ERR_NUMERIC;", "        }", "    }"]
    out += [*each("    ", "NU", "u[i] = s->u_last[i];"),
            "    if (d_hat != NULL) {",
            *each("        ", "NY", "d_hat[i] = s->d_hat_last[i];"),
            "    }", "    return rc;", "}", ""]

    # ---- update
    out += [f"int {name}_update({name}_state *s, const {R} meas[], const {R} ref[],",
            f"                  const {R} u_applied[])", "{", "    int i;",
            *input_check,
            f"    {R} dh[{NAME}_NY];"]
    if ns:
        out.append(f"    {R} xn[{NAME}_NSTATE];")
    out += [f"    if (!{fin('u_applied', 'NU')}) {{", "        s->faults += 1UL;",
            f"        return rc | {NAME}_ERR_NUMERIC;", "    }", "    {"]
    out += guarded_update("        ", "u_applied", "dh", "p", "q")
    out += ["    }"]
    ok_upd = " && ".join(([dh_fin[4:]] if dh_fin else []) + ([fin('xn', 'NSTATE')] if ns else []))
    if ok_upd:
        out += [f"    if (!({ok_upd})) {{", f"        return {name}_num_fault(s, meas, rc);", "    }"]
    if ns:
        out += each("    ", "NSTATE", "s->x[i] = xn[i];")
    out += [*each("    ", "NU", "s->u_last[i] = u_applied[i];"),
            "    s->numeric_run = 0UL;",
            f"    if (rc == {NAME}_OK) {{",
            *each("        ", "NY", "s->d_hat_last[i] = dh[i];")]
    if f["uses_meas_last"]:
        out += each("        ", "NMEAS", "s->meas_last[i] = meas[i];")
    if f["uses_ref_last"]:
        out += each("        ", "NREF", "s->ref_last[i] = ref[i];")
    out += ["    } else {", "        s->faults += 1UL;", "    }", "    return rc;", "}", ""]

    # ---- step
    out += [f"int {name}_step({name}_state *s, const {R} meas[], const {R} ref[],",
            f"                {R} u[], {R} d_hat[])", "{", "    int i;",
            *input_check,
            f"    {R} uc[{NAME}_NU], dh[{NAME}_NY];"]
    if ns:
        out.append(f"    {R} xn[{NAME}_NSTATE];")
    if sat:
        # a non-finite computed u is a numeric fault even though saturation would clip it
        out.append("    int u_ok = 1;  /* the computed u is finite before saturation */")
    out += [f"    if (rc == {NAME}_OK) {{", f"        {R} det;"]
    if graph.fused is not None:
        out += block(graph.fused, [xin, min_, rin],
                     [[f"uc[{i}]" for i in range(nu)], [f"dh[{i}]" for i in range(ny)],
                      [f"xn[{i}]" for i in range(ns)], ["det"]], "f", "        ")
    else:
        out += block(graph.output, [xin, min_, rin], [[f"uc[{i}]" for i in range(nu)],
                                                      [f"dh[{i}]" for i in range(ny)], ["det"]],
                     "o", "        ")
        if sat:
            out += [f"        u_ok = {fin('uc', 'NU')};"]
        out += saturate("        ", "uc")
        out += [f"        {R} dh2[{NAME}_NY];"]
        out += block(graph.update, [xin, min_, rin, [f"uc[{i}]" for i in range(nu)]],
                     [[f"xn[{i}]" for i in range(ns)], [f"dh2[{i}]" for i in range(ny)]], "p", "        ")
        out += ["        (void)dh2;"]
    if singular:
        out += [f"        if (!({fab}(det) >= {thresh})) {{", f"            rc = {NAME}_ERR_SINGULAR;", "        }"]
    else:
        out += ["        (void)det;"]
    out += ["    }", f"    if (rc != {NAME}_OK) {{",
            "        /* held input; the estimator keeps time (see the header) */",
            f"        {R} dh2[{NAME}_NY];",
            *each("        ", "NU", "uc[i] = s->u_last[i];"),
            *each("        ", "NY", "dh[i] = s->d_hat_last[i];")]
    if sat:
        out += ["        u_ok = 1;"]
    out += guarded_update("        ", "uc", "dh2", "h", "k")
    out += ["        (void)dh2;", "    }"]
    # the held branch's dh is d_hat_last (finite): the d_hat check matters for a computed one
    ok_cond = ("u_ok && " if sat else "") + f"{fin('uc', 'NU')}{dh_fin}"
    if ns:
        ok_cond += f" && {fin('xn', 'NSTATE')}"
    out += [f"    if (!({ok_cond})) {{",
            "        /* nothing committed; step does not go on with the held input */",
            f"        rc = {name}_num_fault(s, meas, rc);",
            *each("        ", "NU", "u[i] = s->u_last[i];"),
            "        if (d_hat != NULL) {",
            *each("            ", "NY", "d_hat[i] = s->d_hat_last[i];"),
            "        }", "        return rc;", "    }"]
    if ns:
        out += each("    ", "NSTATE", "s->x[i] = xn[i];")
    out += ["    s->numeric_run = 0UL;",
            f"    if (rc == {NAME}_OK) {{",
            *each("        ", "NU", "s->u_last[i] = uc[i];"),
            *each("        ", "NY", "s->d_hat_last[i] = dh[i];")]
    if f["uses_meas_last"]:
        out += each("        ", "NMEAS", "s->meas_last[i] = meas[i];")
    if f["uses_ref_last"]:
        out += each("        ", "NREF", "s->ref_last[i] = ref[i];")
    out += ["    } else {", "        s->faults += 1UL;", "    }",
            *each("    ", "NU", "u[i] = uc[i];"),
            "    if (d_hat != NULL) {",
            *each("        ", "NY", "d_hat[i] = dh[i];"),
            "    }", "    return rc;", "}", ""]
    text = "\n".join(out).replace("@FINITE@\n", _finite_macros(name, used) + "\n", 1)
    return _drop_unused_counter(text)


_UNROLL = 8


def _bumpless_declaration(name: str, graph) -> list:
    """The header's lines of ``init_bumpless`` (or why there is none)."""
    if graph.bumpless is None:
        why = _c_comment(graph.bumpless_refused or "no bumpless start")
        return [f"/* No {name}_init_bumpless ({name.upper()}_HAS_INIT_BUMPLESS is 0): {why} */"]
    return [
        "/* Start bumplessly, as if the controller had run with u_applied held: the first",
        " * u equals u_applied (clamped to the saturation limits: the return code then has",
        f" * CLAMPED) when ref is at rest on the measured output, as {name}_ref_init(&rs, y)",
        " * puts the setpoint filter; the estimator at its steady state for meas0 and",
        " * u_applied (docs/c-api.md). *s untouched unless OK or CLAMPED (ERR_MEAS: meas0",
        " * not finite; ERR_NUMERIC: u_applied or the state computed from it not finite). */",
        f"int {name}_init_bumpless({name}_state *s, const {name}_real meas0[],",
        f"                     const {name}_real u_applied[]);",
    ]


def _bumpless_source(design, graph, precision: str, f, each, fin, block) -> list:
    """``<name>_init_bumpless`` (:mod:`ude_design.design.bumpless`)."""
    name, NAME = f["name"], f["name"].upper()
    R = f"{name}_real"
    nm, nu, ny, ns, nr = f["nmeas"], f["nu"], f["ny"], f["nstate"], f["nref"]
    out = [f"int {name}_init_bumpless({name}_state *s, const {R} meas0[],",
           f"                     const {R} u_applied[])", "{", "    int i;",
           f"    int rc = {NAME}_OK;",
           f"    {R} ua[{NAME}_NU], x0[{NAME}_NSTATE], dh[{NAME}_NY], rb[{NAME}_NREF];",
           f"    if (!{fin('meas0', 'NMEAS')}) {{", f"        return {NAME}_ERR_MEAS;", "    }",
           f"    if (!{fin('u_applied', 'NU')}) {{", f"        return {NAME}_ERR_NUMERIC;", "    }"]
    out += each("    ", "NU", "ua[i] = u_applied[i];")
    for i, (lo, hi) in enumerate(design.saturation or ()):
        L_ = literal(lo, precision, f"the lower saturation limit of u[{i}]")
        H_ = literal(hi, precision, f"the upper saturation limit of u[{i}]")
        out += [f"    if (ua[{i}] < {L_}) {{", f"        ua[{i}] = {L_};", f"        rc |= {NAME}_CLAMPED;",
                f"    }} else if (ua[{i}] > {H_}) {{", f"        ua[{i}] = {H_};",
                f"        rc |= {NAME}_CLAMPED;", "    }"]
    out += block(graph.bumpless, [[f"meas0[{i}]" for i in range(nm)], [f"ua[{i}]" for i in range(nu)]],
                 [[f"x0[{i}]" for i in range(ns)], [f"dh[{i}]" for i in range(ny)],
                  [f"rb[{i}]" for i in range(nr)]], "b")
    ok = f"{fin('x0', 'NSTATE')} && {fin('dh', 'NY')}"
    if f["uses_ref_last"]:
        ok += f" && {fin('rb', 'NREF')}"
    out += [f"    if (!({ok})) {{", f"        return {NAME}_ERR_NUMERIC;", "    }"]
    out += each("    ", "NSTATE", "s->x[i] = x0[i];")
    out += each("    ", "NU", "s->u_last[i] = ua[i];")
    out += each("    ", "NY", "s->d_hat_last[i] = dh[i];")
    if f["uses_meas_last"]:
        out += each("    ", "NMEAS", "s->meas_last[i] = meas0[i];")
    if f["uses_ref_last"]:
        out += each("    ", "NREF", "s->ref_last[i] = rb[i];")
    else:
        out += ["    (void)rb;"]
    out += ["    s->faults = 0UL;", "    s->numeric_run = 0UL;", "    return rc;", "}", ""]
    return out


def _finite_macros(name: str, used: set) -> str:
    """The ``<NAME>_FINITE<n>`` macros for the array sizes ``used``: written out
    (``isfinite(a[0]) && ...``) up to ``_UNROLL`` entries, one small helper per larger
    size. Written out at every optimisation level: with ``-Os`` gcc neither inlines a
    helper nor unrolls a loop, and the calls and loop overhead then cost more
    instructions per step than the checks themselves (``benchmarks/target_timing.py``)."""
    NAME = name.upper()
    macros = ["/* Finiteness checks, written out for small arrays. */"]
    for n in sorted(used):
        if n > _UNROLL:
            macros += finite_helper(f"{name}_finite{n}", f"{name}_real", n)
            macros.append(f"#define {NAME}_FINITE{n}(v) {name}_finite{n}(v)")
        else:
            macros.append(f"#define {NAME}_FINITE{n}(v) ("
                          + " && ".join(f"isfinite((v)[{i}])" for i in range(n)) + ")")
    return "\n".join(macros)


def _drop_unused_counter(body: str) -> str:
    """Drop ``int i;`` from the functions whose loops were all written out."""
    import re
    parts = body.split("\n}\n")               # top-level function ends
    for k, fn in enumerate(parts):
        if "    int i;\n" in fn and not re.search(r"\bi\b", fn.replace("    int i;\n", "", 1)):
            parts[k] = fn.replace("    int i;\n", "", 1)
    return "\n}\n".join(parts)


def _makefile(name: str, precision: str) -> str:
    NAME = name.upper()
    return (
        f"# {name}.mk: include from your Makefile, e.g.\n"
        f"#   {NAME}_DIR := path/to/this/folder\n"
        f"#   include $({NAME}_DIR)/{name}.mk\n"
        f"#   SRCS += $({NAME}_SRC)\n"
        f"#   CFLAGS += $({NAME}_CFLAGS) -I$({NAME}_INC)\n"
        f"{NAME}_DIR ?= $(dir $(lastword $(MAKEFILE_LIST)))\n"
        f"# the folder with or without a trailing slash\n"
        f"{NAME}_SRC := $({NAME}_DIR:%/=%)/{name}.c $({NAME}_DIR:%/=%)/{name}_ref.c\n"
        f"{NAME}_INC := $({NAME}_DIR:%/=%)\n"
        f"{NAME}_CFLAGS := -std=c99 -ffp-contract=off -Wall -Wextra -pedantic -Wdouble-promotion -Wconversion -Wshadow\n"
        f"# -ffp-contract=off: no fused multiply-add, the float semantics the library was verified with\n"
        f"# Cortex-M4F: -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -Os\n"
    )
