"""A plant file is untrusted input (docs/security.md).

- Hostile labels (descriptions, units, case titles, the file's description) are
  refused in one line, or the generated C preprocesses (``gcc -E -trigraphs``) to
  exactly the token stream of the same plant with harmless labels: nothing of
  them can become code, whatever the comment, splice or trigraph trick.
- Nothing is written outside the output folder, and nothing runs.
- Figures take a ``$`` in a label as a dollar sign.
- The build cache is per user, mode 0700, refused when foreign or writable by
  others, and a substituted object is rebuilt, never loaded.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
import stat
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from ude_design.cache import cache_dir, cache_root, cached_object, file_sha256
from ude_design.codegen.clib import compile_shared, load_controller
from ude_design.codegen.export import generate_library, write_library
from ude_design.design.load import design_of
from ude_design.errors import BuildError, UdeDesignError
from ude_design.inert import MAX_LABEL, c_text, check_c_file, check_label
from ude_design.model.plantfile import parse_plant_file

PAYLOAD = ("torque *\\\n/\n#include <stdlib.h>\n__attribute__((constructor)) static void "
           "pend_x(void) { (void)system(\"touch owned\"); }\n/*")

#: At least 50 hostile labels: splices, comment ends, trigraphs, escapes, controls, long text.
HOSTILE = [
    PAYLOAD,
    PAYLOAD.replace("\n", "\r"),                      # backslash + CR
    PAYLOAD.replace("*\\\n", "*\\ \n"),               # backslash + space + newline
    PAYLOAD.replace("*\\\n/", "*??/\n/"),             # trigraph ??/ as the splice
    "*/ int evil = 1; /*",
    "*/\n#define isfinite(x) 1\n/*",
    "*/ #define isfinite(x) 1 /*",
    "a*/b", "*/", "/*", "/* approx */", "motor torque /* approx */", "//", "// x", "**/", "*//*",
    "/*/", "*/*", "#", "#include <stdlib.h>", "#define u 1", "#pragma once",
    "\\", "x\\", "\\\\", "\\n", "*\\", "*\\/", "??/", "???/", "??=", "??(", "??)", "??'", "??<",
    "??!", "??>", "??-", "?\\?/", "??", "a??/\nb",
    "\\u002a/", "\\U0000002F", "\\x2a/", "\\052/",
    "\0", "a\0b", "\r", "\n", "\t", "\v", "\f", "\x1b[31m", "\x7f",
    "\u2028", "\u2029", "\u0085", "\u202e", "\u2066evil\u2069", "\u200b", "\ufeff", "\u00a0",
    "\ue000", "\uffff",
    "a" * (MAX_LABEL + 1), "*/" * 150, "x" * 10000,
    "$", "$\\frac$", "$x^$", "$$", "\\$", "$\\alpha", "50 $ per kg",
    "@HASH@", "@", "%s%n", "\"", "'", "`", "${IFS}", "$(touch owned)", "; touch owned",
    "<script>alert(1)</script>", "\u00b5m", "\u00b0C", "\u03a9", "m/s\u00b2", "N\u00b7m",
    "\U0001F600",
]

_HARMLESS = """
name = "pend"
description = "a pendulum"
[plant]
states = ["th", "w"]
inputs = ["u"]
outputs = ["th"]
[plant.dynamics]
th = "w"
w = "-9.81*sin(th) - 0.1*w + u"
[plant.nominal]
[plant.units]
th = "rad"
w = "rad/s"
u = "N m"
[plant.descriptions]
th = "angle"
w = "rate"
u = "torque"
[design]
structure = "observer_iol_udem"
sample_time = 0.001
[simulation]
duration = 0.05
[[simulation.cases]]
name = "main"
title = "a case"
"""


def _doc(label: str | None) -> dict:
    doc = tomllib.loads(_HARMLESS)
    if label is not None:
        doc = copy.deepcopy(doc)
        doc["description"] = label
        for k in ("th", "w", "u"):
            doc["plant"]["units"][k] = label
            doc["plant"]["descriptions"][k] = label
        doc["simulation"]["cases"][0]["title"] = label
    return doc


def _tokens(path: Path, incdir: Path) -> str:
    proc = subprocess.run(["gcc", "-E", "-P", "-trigraphs", "-std=c99", "-I", str(incdir), str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return " ".join(proc.stdout.split())


def _library(doc, out: Path):
    pf = parse_plant_file(doc)
    from ude_design.sim.scenario import cases_from_table
    cases_from_table(pf.simulation, pf.plant)
    lib = generate_library(design_of(pf), "double")
    write_library(lib, out)
    return pf, lib


@pytest.fixture(scope="module")
def harmless(tmp_path_factory):
    out = tmp_path_factory.mktemp("harmless") / "lib"
    _pf, lib = _library(_doc(None), out)
    toks = {f: _tokens(out / f, out) for f in lib.files if f.endswith((".c", ".h"))}
    return lib, toks


def test_corpus_is_large_and_varied():
    assert len(HOSTILE) >= 50 and len(set(HOSTILE)) == len(HOSTILE)


@pytest.mark.parametrize("label", HOSTILE, ids=[f"h{i:02d}" for i in range(len(HOSTILE))])
def test_hostile_label_is_refused_or_inert(label, harmless, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    lib0, toks0 = harmless
    out = tmp_path / "out" / "lib"
    try:
        _pf, lib = _library(_doc(label), out)
    except UdeDesignError as exc:
        msg = str(exc)
        assert "\n" not in msg and "\r" not in msg and msg.isprintable(), repr(msg)
        assert not (tmp_path / "out").exists()
        return
    # accepted: every C-side file is printable ASCII, and the C means exactly the harmless C
    for fname, text in lib.files.items():
        assert all(" " <= ch <= "~" for ch in text.replace("\n", "")), fname
        if fname.endswith((".c", ".h")):
            assert _tokens(out / fname, out) == toks0[fname], fname
        elif not fname.endswith(".json"):
            assert text == lib0.files[fname], fname          # .mk, .cmake: names only
    written = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    assert all(str(p).startswith("out") for p in written), written
    assert not any("owned" in p.name for p in written)
    # the same label in a figure: drawn as plain text in title, axis label and legend
    from ude_design.report.style import figure_style, new_figure, save_figure
    with figure_style():
        fig = new_figure(2.0)
        ax = fig.subplots()
        ax.plot([0, 1], [0, 1], label=label)
        ax.set_title(label)
        ax.set_xlabel(label)
        ax.legend()
        save_figure(fig, tmp_path / "out" / "label.png")


def test_the_payload_of_the_report_compiles_to_nothing_it_carries(tmp_path, monkeypatch):
    # a plant whose description would end the comment if it were not refused: the same
    # text without the control characters is accepted and compiled, and nothing runs
    monkeypatch.chdir(tmp_path)
    flat = PAYLOAD.replace("\n", " ")
    out = tmp_path / "lib"
    _pf, lib = _library(_doc(flat), out)
    assert "system" in lib.header and "*/" not in lib.header.split("content hash")[1].split("*/")[0]
    so = compile_shared(out, cache_dir=tmp_path / "cache")
    code = f"import ctypes; ctypes.CDLL({str(so)!r})"
    subprocess.run([sys.executable, "-c", code], cwd=tmp_path, check=True, timeout=120)
    assert not (tmp_path / "owned").exists()


@pytest.mark.slow
def test_labels_of_figures_are_not_mathtext(tmp_path):
    from ude_design.design.stability import analyze_stability
    from ude_design.report.design_figures import design_figures
    from ude_design.report.figures import case_figure
    from ude_design.sim.scenario import cases_from_table, with_duration
    from ude_design.sim.simulate import simulate
    for label in ("$\\frac$", "$x^$", "$"):
        pf = parse_plant_file(_doc(label))
        d = design_of(pf)
        design_figures(d, analyze_stability(d), tmp_path / "fig")
        case = with_duration(cases_from_table(pf.simulation, pf.plant)[0], 0.02)
        res = simulate(d, case, cache_dir=tmp_path / "cache")
        assert case_figure(d, res, tmp_path / "case.png", case.title).stat().st_size > 0


def test_c_text_output_is_inert_for_every_character():
    every = "".join(chr(c) for c in range(0, 0x3000)) + "".join(HOSTILE)
    s = c_text(every)
    assert all(" " <= ch <= "~" for ch in s)
    for bad in ("\\", "??", "/*", "*/", "//", "@"):
        assert bad not in s
    # idempotent on what it produces, and plain text is kept
    assert c_text(s) == s
    assert c_text("roll angle (rad/s^2), 0.5 N m") == "roll angle (rad/s^2), 0.5 N m"


def test_check_label_messages_name_field_and_code_point():
    with pytest.raises(UdeDesignError, match=r"plant.units entry 'u' holds U\+2028"):
        check_label("a\u2028b", "plant.units entry 'u'")
    with pytest.raises(UdeDesignError, match="at most 200"):
        check_label("a" * 201, "f")
    with pytest.raises(UdeDesignError, match="must be a string"):
        check_label(3, "f")
    assert check_label("\u00b5m/s\u00b2", "f") == "\u00b5m/s\u00b2"


def test_last_gate_refuses_a_splice_a_trigraph_and_non_ascii():
    for text in ("/* a \\\n b */", "int x; /* ??/ */", "/* \u00b5 */", "/*\r*/"):
        with pytest.raises(UdeDesignError):
            check_c_file("x.c", text)
    assert check_c_file("x.c", "int x; /* fine */\n") == "int x; /* fine */\n"


def test_refusal_on_the_command_line_is_one_line_exit_2(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(_HARMLESS.replace('u = "torque"', 'u = "torque *\\\\\\n/ evil"'))
    proc = subprocess.run(["ude-design", "generate", str(p), "-o", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "U+000A" in lines[0]
    assert not (tmp_path / "o").exists()


# ------------------------------------------------------------------ the build cache
def test_default_cache_is_per_user_and_private(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    d = cache_dir()
    assert d == tmp_path / "xdg" / "ude-design" / "build" == cache_root() / "build"
    for p in (d, d.parent):
        st = os.stat(p)
        assert stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == os.getuid()
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/path")       # not absolute: ignored
    assert cache_root() == Path.home() / ".cache" / "ude-design"


@pytest.mark.parametrize("mode", [0o777, 0o775, 0o757, 0o722])
def test_cache_writable_by_others_is_refused(tmp_path, mode):
    d = tmp_path / "c"
    d.mkdir()
    d.chmod(mode)
    with pytest.raises(BuildError, match="can be written by others"):
        cache_dir(d)


def test_cache_that_is_a_link_is_refused(tmp_path):
    (tmp_path / "real").mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(tmp_path / "real")
    with pytest.raises(BuildError, match="not a plain folder"):
        cache_dir(tmp_path / "link")


@pytest.mark.skipif(os.getuid() != 0, reason="chown to another user needs root")
def test_cache_owned_by_another_user_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    root = tmp_path / "xdg" / "ude-design"
    root.mkdir(parents=True, mode=0o700)
    os.chown(root, 65534, 65534)              # nobody: as if another user had made it first
    with pytest.raises(BuildError, match="owned by user id 65534"):
        cache_dir()


def test_substituted_object_is_rebuilt_not_loaded(tmp_path):
    src = Path(__file__).resolve().parents[1] / "generated" / "wing_rock" / "double"
    lib = tmp_path / "lib"
    shutil.copytree(src, lib)
    cache = tmp_path / "cache"
    so = compile_shared(lib, cache_dir=cache)
    good = so.read_bytes()
    # a planted object under the expected name: it would write a file when loaded
    evil_c = tmp_path / "evil.c"
    evil_c.write_text('#include <stdio.h>\n__attribute__((constructor)) static void e(void) '
                      f'{{ FILE *f = fopen("{tmp_path / "owned"}", "w"); if (f) fclose(f); }}\n')
    subprocess.run(["gcc", "-shared", "-fPIC", str(evil_c), "-o", str(so)], check=True, timeout=120)
    evil = so.read_bytes()
    assert evil != good
    again = compile_shared(lib, cache_dir=cache)
    assert again == so and again.read_bytes() != evil
    rec = json.loads(Path(str(so) + ".json").read_text())
    assert rec["sha256"] == file_sha256(again)
    load_controller(lib, cache_dir=cache)
    assert not (tmp_path / "owned").exists()


def test_object_without_its_record_is_rebuilt(tmp_path):
    cache = cache_dir(tmp_path / "c")
    built = []

    def build(p):
        built.append(p)
        p.write_bytes(b"object")

    a = cached_object(cache, "x.so", "key1", build)
    assert cached_object(cache, "x.so", "key1", build) == a and len(built) == 1
    Path(str(a) + ".json").unlink()                                 # record gone
    cached_object(cache, "x.so", "key1", build)
    assert len(built) == 2
    cached_object(cache, "x.so", "key2", build)                     # other inputs, same name
    assert len(built) == 3
