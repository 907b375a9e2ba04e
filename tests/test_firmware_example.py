"""The Makefile fragment and example main of every committed library build cleanly."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBS = sorted((ROOT / "generated").glob("*/*/manifest.json"))
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion",
          "-Wconversion", "-Wshadow"]
ARM = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16"]


def test_four_reference_libraries_are_committed():
    names = {(p.parent.parent.name, p.parent.name) for p in LIBS}
    assert names == {("wing_rock", "double"), ("wing_rock", "float"),
                     ("srv02", "double"), ("srv02", "float")}


@pytest.mark.parametrize("manifest", LIBS, ids=lambda p: f"{p.parent.parent.name}-{p.parent.name}")
def test_example_main_compiles_on_host(manifest, tmp_path):
    d = manifest.parent
    name = d.parent.name
    subprocess.run(["gcc", *STRICT, "-O2", "-I", str(d), str(d / "example_main.c"), str(d / f"{name}.c"),
                    str(d / f"{name}_ref.c"), "-o", str(tmp_path / "example"), "-lm"], check=True,
                   capture_output=True)


@pytest.mark.arm
@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
@pytest.mark.parametrize("manifest", LIBS, ids=lambda p: f"{p.parent.parent.name}-{p.parent.name}")
def test_example_main_compiles_for_cortex_m4f(manifest, tmp_path):
    d = manifest.parent
    name = d.parent.name
    for src in ("example_main.c", f"{name}.c", f"{name}_ref.c"):
        subprocess.run(["arm-none-eabi-gcc", *ARM, *STRICT, "-Os", "-I", str(d), "-c", str(d / src),
                        "-o", str(tmp_path / (Path(src).stem + ".o"))], check=True, capture_output=True)


# How a Makefile names the folder: as the README shows it (no trailing slash), with a
# trailing slash, or not at all (the fragment finds its own folder).
DIR_SPELLINGS = {"readme": lambda d: str(d), "trailing_slash": lambda d: f"{d}/", "unset": None}


@pytest.mark.skipif(shutil.which("make") is None, reason="make not installed")
@pytest.mark.parametrize("spelling", sorted(DIR_SPELLINGS))
@pytest.mark.parametrize("manifest", LIBS, ids=lambda p: f"{p.parent.parent.name}-{p.parent.name}")
def test_makefile_fragment_builds_the_library(manifest, spelling, tmp_path):
    """The README's usage (``<NAME>_DIR := path/to/folder``, ``include
    $(<NAME>_DIR)/<name>.mk``, ``SRCS += $(<NAME>_SRC)``): every source of
    ``<NAME>_SRC`` compiles with the fragment's flags and links with example_main.c."""
    d = manifest.parent
    name = d.parent.name
    NAME = name.upper()
    mk = (d / f"{name}.mk").read_text()
    assert re.search(rf"^{NAME}_SRC :=", mk, re.M) and re.search(rf"^{NAME}_INC :=", mk, re.M)
    spell = DIR_SPELLINGS[spelling]
    head = (f"{NAME}_DIR := {spell(d)}\ninclude $({NAME}_DIR)/{name}.mk\n" if spell
            else f"include {d}/{name}.mk\n")
    (tmp_path / "Makefile").write_text(
        head +
        f"SRCS   += $({NAME}_SRC) {d}/example_main.c\n"
        f"CFLAGS += $({NAME}_CFLAGS) -Werror -I$({NAME}_INC) -O2\n"
        "OBJS := $(notdir $(SRCS:.c=.o))\n"
        "vpath %.c $(sort $(dir $(SRCS)))\n"
        "firmware: $(OBJS)\n\tgcc $^ -o $@ -lm\n"
        "%.o: %.c\n\tgcc $(CFLAGS) -c $< -o $@\n"
        "print-srcs:\n\t@echo $(SRCS)\n")
    proc = subprocess.run(["make", "-s", "-C", str(tmp_path), "firmware"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    srcs = subprocess.run(["make", "-s", "--no-print-directory", "-C", str(tmp_path), "print-srcs"],
                          capture_output=True, text=True, check=True).stdout.split()
    # both sources of the library, each an existing file
    assert sorted(Path(s).name for s in srcs) == sorted([f"{name}.c", f"{name}_ref.c", "example_main.c"])
    assert all(Path(s).is_file() for s in srcs), srcs
    for obj in (f"{name}.o", f"{name}_ref.o", "example_main.o", "firmware"):
        assert (tmp_path / obj).stat().st_size > 0
