"""Every fenced code block of README.md and docs/*.md runs, or is validated, as a
reader would use it (docs/architecture.md, "Documentation blocks").

* ``toml``: parsed, then loaded as a plant file: a whole plant file (it has
  ``[plant.dynamics]``) as it is; a fragment (a ``[design]`` table, ``[plant.true]``,
  ``[simulation]``, ...) merged into a base plant file, ``examples/wing_rock.toml``
  unless the block is preceded by ``<!-- plant: examples/X.toml -->``. A fragment's
  top-level table replaces the base's (``[plant]``: each of its sub-tables does).
  Then every table is checked by the code that reads it: the analysis and design,
  ``[simulation]`` and its cases, ``[verify]``, ``[robustness]``, ``[tune]``.
* ``python``: run in an empty working folder.
* ``c``: compiled with the strict flags after the library's headers, ``<name>`` and
  ``<NAME>`` read as the committed wing_rock library (so documented prototypes must
  be the header's).
* ``make``: the Makefile fragment, its path pointed at ``generated/``; every source it
  lists is compiled (with the Arm cross compiler and the flags as shown when it is
  installed; else with the host compiler, the ``-m`` CPU flags left out).
* ``sh``: ``pip install`` lines are validated (the extras exist), not run; an
  ``apt-get install`` must install only packages ``.ci/run`` installs; the test command
  must be the one ``.ci/run`` runs; ``ude-design`` commands run in an empty folder, with
  the shortening flags ``--duration`` / ``--samples`` where a full run would not fit the
  suite's budget (marked ``slow``).
* ``text``: an output, a drawing or an equation: not run.
* ``<!-- illustration -->`` on the line before a fence: a synopsis or a fragment
  with placeholders (``<name>``, ``PLANT``): not run.

docs/tutorial.md has conventions of its own (``<!-- file: PATH -->``, outputs) and is
run by tests/test_tutorial.py.
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
import tomllib
import warnings
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
SKIPPED_PAGES = {"tutorial.md"}               # tests/test_tutorial.py
LANGUAGES = {"sh", "toml", "python", "c", "make", "cmake", "text"}
ILLUSTRATION = "<!-- illustration -->"
PLANT_MARK = re.compile(r"^<!-- plant: (\S+) -->$")
FENCE = re.compile(r"^(\s*)```(.*)$")
LIB = ROOT / "generated" / "wing_rock" / "double"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
          "-Wconversion", "-Wshadow"]
# the shortening flags of a verb whose full run would not fit the suite's budget
SHORTEN = {"run": ["--duration", "0.5"], "compare": ["--duration", "0.5"],
           "report": ["--duration", "0.5"], "target": ["--samples", "1000"],
           "verify": ["--samples", "200"], "robustness": ["--samples", "4"]}


@dataclass(frozen=True)
class Block:
    page: str
    line: int
    lang: str
    body: str
    marks: tuple

    @property
    def id(self) -> str:
        return f"{self.page}:{self.line}-{self.lang}"


def blocks_of(path: Path) -> list[Block]:
    lines = path.read_text().splitlines()
    out, k = [], 0
    while k < len(lines):
        m = FENCE.match(lines[k])
        if not m:
            k += 1
            continue
        indent, lang, start = m.group(1), m.group(2).strip(), k
        body = []
        k += 1
        while k < len(lines) and lines[k].strip() != "```":
            body.append(lines[k][len(indent):] if lines[k].startswith(indent) else lines[k])
            k += 1
        assert k < len(lines), f"{path.name}:{start + 1}: unclosed fence"
        marks = tuple(lines[j].strip() for j in (start - 1,) if j >= 0 and lines[j].strip().startswith("<!--"))
        out.append(Block(path.relative_to(ROOT).as_posix(), start + 1, lang, "\n".join(body) + "\n", marks))
        k += 1
    return out


ALL = [b for p in PAGES if p.name not in SKIPPED_PAGES for b in blocks_of(p)]


def of(lang: str) -> list:
    return [pytest.param(b, id=b.id) for b in ALL if b.lang == lang and ILLUSTRATION not in b.marks]


def test_every_block_names_its_language():
    bad = [b.id for b in ALL if b.lang not in LANGUAGES]
    assert not bad, f"fences without a known language ({sorted(LANGUAGES)}): {bad}"
    assert len(ALL) >= 30
    # the marker is used, and only on blocks that are meant to be run otherwise
    assert any(ILLUSTRATION in b.marks for b in ALL)
    assert not [b.id for b in ALL if ILLUSTRATION in b.marks and b.lang == "text"]


# ---------------------------------------------------------------------------- TOML
def merged(base: dict, fragment: dict) -> dict:
    out = dict(base)
    for key, value in fragment.items():
        if key == "plant" and isinstance(value, dict):
            out["plant"] = {**base.get("plant", {}), **value}
        else:
            out[key] = value
    return out


def toml_text(doc: dict) -> str:
    """A TOML document of plain tables, arrays of tables and values (what plant files hold)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        raise TypeError(type(v))

    lines = []

    def table(prefix, d):
        simple = {k: v for k, v in d.items()
                  if not isinstance(v, dict) and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v)
                                                      and prefix)}
        if prefix:
            lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {value(v)}" for k, v in simple.items())
        for k, v in d.items():
            if isinstance(v, dict):
                table(f"{prefix}.{k}" if prefix else k, v)
            elif k not in simple:
                for item in v:
                    lines.append(f"[[{prefix}.{k}]]")
                    lines.extend(f"{kk} = {value(vv)}" for kk, vv in item.items())
    table("", doc)
    return "\n".join(lines) + "\n"


def check_plant_file(path: Path) -> None:
    from ude_design.design.load import design_of
    from ude_design.model.plantfile import load_plant_file
    from ude_design.sim.robustness.spec import campaign_from_table
    from ude_design.sim.scenario import cases_from_table, scenario_from_table
    from ude_design.verify.host import VerifySettings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pf = load_plant_file(str(path))
        design_of(pf)
        main = scenario_from_table(pf.simulation, pf.plant)
        cases_from_table(pf.simulation, pf.plant)
        VerifySettings.from_table(pf.verify, pf.plant, simulation_initial_state=main.initial_state)
        if pf.robustness:
            campaign_from_table(pf.robustness, pf)
        if pf.tune:
            from ude_design.tune import tune_settings
            tune_settings(pf.tune)


@pytest.mark.parametrize("block", of("toml"))
def test_toml_block_loads_as_a_plant_file(block, tmp_path):
    doc = tomllib.loads(block.body)
    base = next((PLANT_MARK.match(m).group(1) for m in block.marks if PLANT_MARK.match(m)), None)
    whole = isinstance(doc.get("plant"), dict) and "dynamics" in doc["plant"]
    path = tmp_path / "plant.toml"
    if whole:
        assert base is None, f"{block.id}: a whole plant file needs no base"
        path.write_text(block.body)
    else:
        base_doc = tomllib.loads((ROOT / (base or "examples/wing_rock.toml")).read_text())
        path.write_text(toml_text(merged(base_doc, doc)))
        assert tomllib.loads(path.read_text()) == merged(base_doc, doc)
    check_plant_file(path)


def test_a_fragment_is_checked_by_its_tables_reader(tmp_path):
    """The merge and the checks see a wrong fragment: [robustness] with both
    parameters and a grid is refused, as docs/robustness.md says."""
    from ude_design.errors import UdeDesignError
    base = tomllib.loads((ROOT / "examples" / "wing_rock.toml").read_text())
    frag = tomllib.loads('[robustness.parameters]\nc6 = { min = 0.3, max = 1.5 }\n'
                         '[robustness.grid]\nc6 = { min = 0.3, max = 2.4, points = 36 }\n')
    path = tmp_path / "plant.toml"
    path.write_text(toml_text(merged(base, frag)))
    with pytest.raises(UdeDesignError):
        check_plant_file(path)


# -------------------------------------------------------------------------- Python
@pytest.mark.parametrize("block", of("python"))
def test_python_block_runs(block, tmp_path, monkeypatch):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    monkeypatch.chdir(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exec(compile(block.body, block.id, "exec"), {"__name__": "__main__"})
    plt.close("all")


# ------------------------------------------------------------------------------- C
def _as_wing_rock(text: str) -> str:
    return text.replace("<NAME>", "WING_ROCK").replace("<name>", "wing_rock")


@pytest.mark.skipif(shutil.which("gcc") is None, reason="host C compiler missing")
@pytest.mark.parametrize("block", of("c"))
def test_c_block_compiles_against_the_headers(block, tmp_path):
    src = tmp_path / "block.c"
    src.write_text('#include "wing_rock.h"\n#include "wing_rock_ref.h"\n' + _as_wing_rock(block.body))
    proc = subprocess.run(["gcc", *STRICT, "-I", str(LIB), "-c", str(src), "-o", str(tmp_path / "block.o")],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


# ---------------------------------------------------------------------------- make
@pytest.mark.skipif(shutil.which("make") is None or shutil.which("gcc") is None,
                    reason="make or gcc missing")
@pytest.mark.parametrize("block", of("make"))
def test_make_block_builds_every_source(block, tmp_path):
    body = block.body.replace("path/to/generated/", f"{ROOT / 'generated'}/")
    assert body != block.body, "the fragment names no path/to/generated/ folder"
    cross = shutil.which("arm-none-eabi-gcc")
    rules = ("OBJS := $(notdir $(SRCS:.c=.o))\n"
             "vpath %.c $(sort $(dir $(SRCS)))\n"
             "all: $(OBJS)\n"
             "%.o: %.c\n\t$(CC) $(CFLAGS) -Werror -c $< -o $@\n"
             "print-srcs:\n\t@echo $(SRCS)\n")
    if not cross:
        rules = "CFLAGS := $(filter-out -m%,$(CFLAGS))\n" + rules
    (tmp_path / "Makefile").write_text(body + rules)
    cc = f"CC={cross or 'gcc'}"
    proc = subprocess.run(["make", "-s", "-C", str(tmp_path), cc, "all"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    srcs = subprocess.run(["make", "-s", "--no-print-directory", "-C", str(tmp_path), "print-srcs"],
                          capture_output=True, text=True, check=True).stdout.split()
    assert len(srcs) >= 2 and all(Path(s).is_file() for s in srcs), srcs
    for s in srcs:
        assert (tmp_path / (Path(s).stem + ".o")).stat().st_size > 0


# ------------------------------------------------------------------------------ sh
def commands(block: Block) -> list[list[str]]:
    text = block.body.replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.split(" #", 1)[0].strip()
        if line and not line.startswith("#"):
            out.extend(shlex.split(part) for part in line.split("&&"))
    return out


def ci_script() -> str:
    return (ROOT / ".ci" / "run").read_text()


def check_pip_install(argv: list[str]) -> None:
    """``pip install .`` / ``pip install '.[a,b]'`` from the repository: validated, not run."""
    targets = [a for a in argv[2:] if not a.startswith("-")]
    assert targets, argv
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for t in targets:
        m = re.fullmatch(r"\.(?:\[([\w,-]+)\])?", t)
        assert m, f"{argv}: installs {t!r}, not this project"
        for extra in (m.group(1) or "").split(","):
            assert not extra or extra in extras, f"{argv}: no extra {extra!r} in pyproject.toml"


def check_apt_install(argv: list[str]) -> None:
    pkgs = [a for a in argv[argv.index("install") + 1:] if not a.startswith("-")]
    ci = ci_script()
    missing = [p for p in pkgs if not re.search(rf"(?<![\w-]){re.escape(p)}(?![\w-])", ci)]
    assert not missing, f"{argv}: .ci/run does not install {missing}"


def check_test_command(argv: list[str]) -> None:
    """The README's test command is the one .ci/run runs (it is not run from inside the suite)."""
    assert argv[:3] == ["python", "-m", "pytest"], argv
    assert re.search(r"^\s*pip install '\.\[test\]' && python -m pytest\s*$", ci_script(), re.M), \
        ".ci/run does not run the README's test command"


def _kind(argv: list[str]) -> str:
    a = argv[1:] if argv[:1] == ["sudo"] else argv
    if a[:2] == ["pip", "install"]:
        return "pip"
    if a[:2] == ["apt-get", "install"]:
        return "apt"
    if a[:3] == ["python", "-m", "pytest"]:
        return "pytest"
    if a[:1] == ["ude-design"]:
        return "ude-design"
    return "other"


SH = of("sh")


@pytest.mark.parametrize("block", SH)
def test_sh_block_installs_are_valid(block):
    """Each line is a known kind; installs and the test command are validated."""
    for argv in commands(block):
        kind = _kind(argv)
        assert kind != "other", f"{block.id}: no rule for {argv}"
        a = argv[1:] if argv[0] == "sudo" else argv
        if kind == "pip":
            check_pip_install(a)
        elif kind == "apt":
            check_apt_install(a)
        elif kind == "pytest":
            check_test_command(a)
        else:
            assert a[1] in SHORTEN or a[1] in {"analyze", "design", "generate"}, f"{block.id}: {a}"


@pytest.mark.slow
@pytest.mark.parametrize("block", [b for b in SH if any(_kind(a) == "ude-design" for a in commands(b.values[0]))])
def test_sh_block_commands_run(block, tmp_path):
    from ude_design.target import cross
    for argv in commands(block):
        if _kind(argv) != "ude-design":
            continue
        if argv[1] == "target" and cross.find_toolchain() is None:
            pytest.skip("needs the Arm cross tools and QEMU")
        cmd = [sys.executable, "-m", "ude_design.cli", *argv[1:], *SHORTEN.get(argv[1], [])]
        proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=1200,
                              stdin=subprocess.DEVNULL, env=dict(os.environ, MPLBACKEND="Agg"))
        assert proc.returncode == 0, f"{argv}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"


# ------------------------------------------------------------------ names in the text
DOC_TEXTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "codegen" / "target" / "README.md",
             ROOT / "generated" / "README.md"]
MODULE_PATH = re.compile(r"\bude_design/[\w/]+\.py\b|\b(?:model|design|codegen|target|sim|verify|report)/[\w/]+\.py\b")
DOTTED = re.compile(r"\bude_design(?:\.[A-Za-z_]\w*)+")


def test_module_paths_named_in_the_docs_exist():
    """A path such as ``ude_design/sim/scenario.py`` (or ``sim/scenario.py``, under
    ``ude_design/``) names a file of the repository."""
    stale = [f"{p.relative_to(ROOT)}: {m}" for p in DOC_TEXTS for m in MODULE_PATH.findall(p.read_text())
             if not (ROOT / m).exists() and not (ROOT / "ude_design" / m).exists()]
    assert not stale, stale


def _resolves(name: str) -> bool:
    import importlib
    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for attr in parts[i:]:
            if not hasattr(obj, attr):
                return False
            obj = getattr(obj, attr)
        return True
    return False


def test_dotted_names_in_docs_and_docstrings_resolve():
    """``ude_design.x.y`` in the docs and in the package's own text (docstrings,
    comments) is a module or an attribute that exists."""
    texts = [*DOC_TEXTS, *sorted((ROOT / "ude_design").rglob("*.py"))]
    stale = sorted({f"{p.relative_to(ROOT)}: {name}" for p in texts
                    for name in (m.rstrip(".") for m in DOTTED.findall(p.read_text()))
                    if not name.startswith("ude_design._") and not _resolves(name)})
    assert not stale, stale
