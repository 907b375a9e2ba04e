"""The CMake fragment ``<name>.cmake`` of a generated library.

* host: a project that ``include()``s it and links the target builds with
  ``-Werror`` (``<NAME>_WERROR``), and its program runs the setpoint filter and
  the controller;
* Cortex-M4F: the same project with an arm-none-eabi toolchain file, linked
  with the emulated board's startup and linker script, runs under QEMU;
* the fragment's target carries the controller and the setpoint filter, and
  including it twice is harmless.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from ude_design.codegen.export import generate_library, write_library
from ude_design.model.plantfile import load_plant_file
from ude_design.pipeline import design_of
from ude_design.resources import codegen_dir
from ude_design.target import cross

pytestmark = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("gcc") is None,
                                reason="cmake or gcc missing")

DEMO = r"""
#include <stdio.h>
#include "srv02.h"
#include "srv02_ref.h"

int main(void)
{
    srv02_state c;
    srv02_ref_state f;
    srv02_real meas[SRV02_NMEAS] = { 0 };
    srv02_real y0[SRV02_NY] = { 0 };
    srv02_real w[SRV02_NY] = { 0.5f };
    srv02_real ref[SRV02_NREF];
    srv02_real u[SRV02_NU];
    int k, rc = 0;
    if (srv02_init(&c, meas) != SRV02_OK || srv02_ref_init(&f, y0) != SRV02_OK) {
        return 1;
    }
    for (k = 0; k < 100; ++k) {
        rc |= srv02_ref_step(&f, w, ref);
        rc |= srv02_step(&c, meas, ref, u, NULL);
    }
    printf("rc %d r %.4f\n", rc, (double)ref[SRV02_REF_THETA]);
    return rc;
}
"""

CMAKELISTS = """
cmake_minimum_required(VERSION 3.13)
project(demo C)
include(${CMAKE_CURRENT_SOURCE_DIR}/lib/srv02.cmake)
include(${CMAKE_CURRENT_SOURCE_DIR}/lib/srv02.cmake)
add_executable(demo demo.c @EXTRA_SOURCES@)
target_link_libraries(demo PRIVATE srv02)
@EXTRA@
"""

TOOLCHAIN = """
set(CMAKE_SYSTEM_NAME Generic)
set(CMAKE_SYSTEM_PROCESSOR arm)
set(CMAKE_C_COMPILER arm-none-eabi-gcc)
set(CMAKE_TRY_COMPILE_TARGET_TYPE STATIC_LIBRARY)
set(CMAKE_C_FLAGS_INIT "-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16")
"""


def _project(tmp_path: Path, extra_sources: str = "", extra: str = "") -> Path:
    d = design_of(load_plant_file("srv02"))
    write_library(generate_library(d, "float"), tmp_path / "lib")
    (tmp_path / "demo.c").write_text(DEMO)
    (tmp_path / "CMakeLists.txt").write_text(
        CMAKELISTS.replace("@EXTRA_SOURCES@", extra_sources).replace("@EXTRA@", extra))
    return tmp_path


def _build(src: Path, build: Path, *args) -> None:
    for cmd in (["cmake", "-S", str(src), "-B", str(build), "-DSRV02_WERROR=ON", *args],
                ["cmake", "--build", str(build), "--verbose"]):
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        if "--build" in cmd:
            # the library's sources were compiled with the fragment's flags
            assert "-Werror" in proc.stdout and "-ffp-contract=off" in proc.stdout
            assert "srv02_ref.c" in proc.stdout and "-Wconversion" in proc.stdout


def test_host_build_runs(tmp_path):
    src = _project(tmp_path / "src")
    _build(src, tmp_path / "build")
    run = subprocess.run([str(tmp_path / "build" / "demo")], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    rc, r = run.stdout.split()[1], float(run.stdout.split()[3])
    assert rc == "0" and 0.0 < r < 0.5          # the filtered reference on its way to 0.5


@pytest.mark.slow
@pytest.mark.arm
@pytest.mark.skipif(cross.find_toolchain() is None, reason="cross tools missing")
def test_cortex_m4f_build_runs_under_qemu(tmp_path):
    board = codegen_dir() / "target"
    extra = (f'target_compile_definitions(demo PRIVATE MPS2_SEMIHOSTING)\n'
             f'target_link_options(demo PRIVATE -T{board / "mps2" / "link.ld"} -nostartfiles '
             f'--specs=rdimon.specs)\n')
    src = _project(tmp_path / "src", extra_sources=str(board / "common" / "startup.c"), extra=extra)
    (tmp_path / "arm.cmake").write_text(TOOLCHAIN)
    _build(src, tmp_path / "build", f"-DCMAKE_TOOLCHAIN_FILE={tmp_path / 'arm.cmake'}")
    elf = tmp_path / "build" / "demo"
    assert elf.read_bytes()[:4] == b"\x7fELF"
    run = subprocess.run(["qemu-system-arm", "-M", "mps2-an386", "-nographic", "-semihosting",
                          "-kernel", str(elf)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    host = _project(tmp_path / "hsrc")
    _build(host, tmp_path / "hbuild")
    on_host = subprocess.run([str(tmp_path / "hbuild" / "demo")], capture_output=True, text=True).stdout
    assert run.stdout.split()[:2] == ["rc", "0"]
    # float on the M4F and float on the host: the same filter, to the printed digits
    assert run.stdout.strip() == on_host.strip()
