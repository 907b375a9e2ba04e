"""The committed libraries under generated/ are what the generator writes today,
byte for byte (API, command line, fresh interpreters with different hash seeds);
the manifest pins the text-shaping packages and carries the content hash of the
header and source; ``write_library`` refuses to overwrite files that are not its
own but replaces its own previous output.
"""
from __future__ import annotations

import filecmp
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

from ude_design.cli import main
from ude_design.outdir import MANIFEST
from ude_design.errors import CodegenError
from ude_design.codegen.export import generate_library, write_library
from ude_design.pipeline import load_design

ROOT = Path(__file__).resolve().parents[1]
GENERATED = ROOT / "generated"
# (built-in plant, folder, precision): the commands of generated/README.md
LIBS = [("wing-rock", "wing_rock", "double"), ("wing-rock", "wing_rock", "float"),
        ("srv02", "srv02", "double"), ("srv02", "srv02", "float")]
FILES = {n: {f"{n}.h", f"{n}.c", f"{n}.mk", f"{n}.cmake", f"{n}_ref.h", f"{n}_ref.c", "manifest.json",
             "example_main.c"} for n in ("wing_rock", "srv02")}

GENERATE_ALL = """
import sys
from pathlib import Path
from ude_design.codegen.export import generate_library, write_library
from ude_design.pipeline import load_design
out = Path(sys.argv[1])
for plant, folder in (("wing-rock", "wing_rock"), ("srv02", "srv02")):
    _, design, _ = load_design(plant)
    for precision in ("double", "float"):
        write_library(generate_library(design, precision), out / folder / precision)
"""


def committed(folder: str, precision: str) -> Path:
    return GENERATED / folder / precision


def assert_same_tree(a: Path, b: Path, *, manifest: bool = False) -> None:
    """The library files of ``a`` and ``b`` are the same; with ``manifest``, ``a`` also
    holds the output folder's manifest, listing exactly them (``ude-design generate``
    writes it; ``write_library`` does not)."""
    names_a = sorted(p.name for p in a.iterdir() if p.name != MANIFEST)
    names_b = sorted(p.name for p in b.iterdir() if p.name != MANIFEST)
    assert names_a == names_b, (a, b)
    if manifest:
        assert json.loads((a / MANIFEST).read_text())["files"] == names_a
    for name in names_a:
        assert (a / name).read_bytes() == (b / name).read_bytes(), f"{a / name} != {b / name}"


def cli_command() -> list:
    exe = shutil.which("ude-design")
    return [exe] if exe else [sys.executable, "-m", "ude_design.cli"]


@pytest.fixture(scope="module")
def designs():
    return {plant: load_design(plant)[1] for plant in ("wing-rock", "srv02")}


@pytest.fixture(scope="module")
def processes(tmp_path_factory):
    """Fresh interpreters, started together: the CLI for each committed library, and
    the API twice with different hash seeds (set and dict order must not leak)."""
    root = tmp_path_factory.mktemp("regen")
    procs = {}
    for plant, folder, precision in LIBS:
        out = root / "cli" / folder / precision
        procs[("cli", folder, precision)] = (out, subprocess.Popen(
            [*cli_command(), "generate", plant, "-o", str(out), "--precision", precision],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    for seed in ("0", "4242"):
        out = root / f"api_seed{seed}"
        env = dict(os.environ, PYTHONHASHSEED=seed)
        procs[("api", seed)] = (out, subprocess.Popen(
            [sys.executable, "-c", GENERATE_ALL, str(out)], env=env,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    results = {}
    for key, (out, proc) in procs.items():
        stdout, stderr = proc.communicate(timeout=300)
        results[key] = (out, proc.returncode, stdout, stderr)
    return results


# --------------------------------------------------------------------- regeneration
@pytest.mark.parametrize("plant,folder,precision", LIBS)
def test_api_regenerates_committed(designs, tmp_path, plant, folder, precision):
    lib = generate_library(designs[plant], precision)
    ref = committed(folder, precision)
    assert set(lib.files) == FILES[folder] == {p.name for p in ref.iterdir()} - {MANIFEST}
    for name, text in lib.files.items():
        assert text.encode() == (ref / name).read_bytes(), name
    write_library(lib, tmp_path / "out")
    assert_same_tree(tmp_path / "out", ref)


@pytest.mark.slow
@pytest.mark.parametrize("plant,folder,precision", LIBS)
def test_cli_regenerates_committed(processes, plant, folder, precision):
    out, rc, stdout, stderr = processes[("cli", folder, precision)]
    assert rc == 0, stderr
    assert stdout.startswith(f"wrote {len(FILES[folder])} files to {out}/")
    assert_same_tree(out, committed(folder, precision), manifest=True)


@pytest.mark.slow
def test_separate_processes_agree(processes):
    (a, rc_a, _, err_a), (b, rc_b, _, err_b) = processes[("api", "0")], processes[("api", "4242")]
    assert rc_a == 0 and rc_b == 0, err_a + err_b
    for _, folder, precision in LIBS:
        assert_same_tree(a / folder / precision, b / folder / precision)
        assert_same_tree(a / folder / precision, committed(folder, precision))


# --------------------------------------------------------------------- manifest
def pinned() -> dict:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    return dict(re.fullmatch(r"([A-Za-z0-9_.-]+)==([^;,\s]+)", d.strip()).groups()
                for d in deps if "==" in d)


@pytest.mark.parametrize("plant,folder,precision", LIBS)
def test_manifest_versions_and_hash(plant, folder, precision):
    d = committed(folder, precision)
    manifest = json.loads((d / "manifest.json").read_text())
    pins = pinned()
    assert {"casadi", "sympy"} <= set(pins)
    for pkg in ("casadi", "sympy"):
        assert manifest["versions"][pkg] == pins[pkg] == metadata.version(pkg)
    assert manifest["name"] == folder and manifest["precision"] == precision
    hdr = (d / f"{folder}.h").read_text()
    src = (d / f"{folder}.c").read_text()
    digest = manifest["content_hash"]
    assert re.fullmatch(r"sha256:[0-9a-f]{64}", digest)
    assert re.search(rf"^ \* content hash: {digest}$", hdr, re.M)
    assert src.splitlines()[0].endswith(f"content hash: {digest} */")
    packages = re.search(r"^ \* packages: (.*)$", hdr, re.M).group(1).split(", ")
    assert sorted(packages) == sorted(f"{k} {v}" for k, v in manifest["versions"].items())
    # the hash is that of header and source with the hash itself left out
    body = hdr.replace(digest, "@HASH@") + "\0" + src.replace(digest, "@HASH@")
    assert "sha256:" + hashlib.sha256(body.encode()).hexdigest() == digest


def test_hashes_differ_between_builds():
    hashes = {json.loads((committed(f, p) / "manifest.json").read_text())["content_hash"]
              for _, f, p in LIBS}
    assert len(hashes) == 4


# --------------------------------------------------------------------- write_library
@pytest.fixture(scope="module")
def wing_rock_lib(designs):
    return generate_library(designs["wing-rock"], "double")


def test_write_refuses_unrelated_files(tmp_path, wing_rock_lib):
    d = tmp_path / "project"
    d.mkdir()
    (d / "wing_rock.c").write_text("/* my own controller */\nint main(void) { return 0; }\n")
    with pytest.raises(CodegenError, match="wing_rock.c"):
        write_library(wing_rock_lib, d)
    assert (d / "wing_rock.c").read_text().startswith("/* my own controller */")
    assert sorted(p.name for p in d.iterdir()) == ["wing_rock.c"]      # nothing written


@pytest.mark.parametrize("manifest", ['{"name": "srv02"}', '{"tool": "other"}', "not json"])
def test_write_refuses_foreign_manifest(tmp_path, wing_rock_lib, manifest):
    d = tmp_path / "project"
    d.mkdir()
    (d / "manifest.json").write_text(manifest)
    (d / "wing_rock.h").write_text("/* hand-written */\n")
    with pytest.raises(CodegenError):
        write_library(wing_rock_lib, d)
    assert (d / "manifest.json").read_text() == manifest
    assert (d / "wing_rock.h").read_text() == "/* hand-written */\n"


def test_write_overwrites_own_output(tmp_path, wing_rock_lib, designs):
    d = tmp_path / "lib"
    write_library(wing_rock_lib, d)
    (d / "wing_rock.c").write_text("/* edited by hand */\n")
    (d / "notes.txt").write_text("keep me\n")
    # a float build of the same library replaces the double one in place
    write_library(generate_library(designs["wing-rock"], "float"), d)
    assert_same_tree_except(d, committed("wing_rock", "float"), extra={"notes.txt"})
    write_library(wing_rock_lib, d)
    assert_same_tree_except(d, committed("wing_rock", "double"), extra={"notes.txt"})
    assert (d / "notes.txt").read_text() == "keep me\n"
    assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]


def assert_same_tree_except(d: Path, ref: Path, extra: set) -> None:
    assert {p.name for p in d.iterdir()} == {p.name for p in ref.iterdir()} - {MANIFEST} | extra
    for p in ref.iterdir():
        if p.name == MANIFEST:
            continue
        assert filecmp.cmp(p, d / p.name, shallow=False), p.name


def test_cli_refuses_with_one_error_line(tmp_path, capsys):
    d = tmp_path / "project"
    d.mkdir()
    (d / "wing_rock.h").write_text("/* mine */\n")
    assert main(["generate", "wing-rock", "-o", str(d)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "wing_rock.h" in lines[0]
    assert "Traceback" not in captured.err and captured.out == ""
    assert (d / "wing_rock.h").read_text() == "/* mine */\n"
    # --force never replaces a file it did not write: refused in one line too
    assert main(["generate", "wing-rock", "-o", str(d), "--force"]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and "wing_rock.h" in lines[0] and "--force" in lines[0]
    assert (d / "wing_rock.h").read_text() == "/* mine */\n"
    # its own output it replaces without --force (the manifest lists it)
    (d / "wing_rock.h").unlink()
    assert main(["generate", "wing-rock", "-o", str(d)]) == 0
    assert_same_tree(d, committed("wing_rock", "double"), manifest=True)
    assert main(["generate", "wing-rock", "-o", str(d), "--precision", "float"]) == 0
    assert_same_tree(d, committed("wing_rock", "float"), manifest=True)


def test_generate_warns_when_the_linear_verdict_fails(tmp_path, capsys):
    from ude_design.cli import main
    # by hand: an outer-loop pole at +1 (allowed on request) leaves y - r growing
    # like e^t whatever the estimator does, so the loop is unstable
    assert main(["generate", "wing-rock", "-o", str(tmp_path / "bad"), "--outer-poles", "1,-2",
                 "--allow-unstable"]) == 0
    out, err = capsys.readouterr()
    assert out.startswith("wrote 8 files") and (tmp_path / "bad" / "wing_rock.c").is_file()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("warning: the design's linear verdict is FAIL (")
    assert "unstable" in lines[0]
    # the paper's design (WARN, fragile but stable) is written without a word
    assert main(["generate", "wing-rock", "-o", str(tmp_path / "ok")]) == 0
    assert capsys.readouterr().err == ""
