"""Instruction counts of the PIL program on the emulated boards (ude_design.target.timing).

* the same build gives the same counts, and two builds of the same library too;
* the SysTick counts equal QEMU's own execution trace (``-singlestep -d
  exec,nochain``), read here by a parser of this file: the lines from the
  function's first instruction to the address after the ``blx`` in the
  measuring function (found in the disassembly here);
* they agree with an independent program written here, which reads SysTick
  around direct calls of ``step``;
* the cycle range of the two-instruction stand-in, worked out by hand from the
  cores' published tables, is what the estimate gives;
* the classifier puts hand-picked instructions in the classes the tables use.
"""
from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from ude_design.codegen.export import generate_library, write_library
from ude_design.model.plantfile import load_plant_file
from ude_design.pipeline import design_of
from ude_design.resources import baseline_dir, codegen_dir
from ude_design.target import cross
from ude_design.target.boards import get_board
from ude_design.target.cycles import classify, instruction_cycles
from ude_design.target.timing import (estimate, executed_mix, fault_records, instruction_counts,
                                      restart_at, traced_counts)
from ude_design.target.trace import calls_of, disassemble, symbol_address

_TOOLCHAIN = cross.find_toolchain()

pytestmark = [
    pytest.mark.arm,
    pytest.mark.skipif(_TOOLCHAIN is None, reason="cross tools missing; install with: "
                       + cross.install_hint()),
]

N = 6
PHI = (0.2 * np.cos(np.arange(N) * 0.3)).reshape(-1, 1)
REF = np.column_stack([0.1 * np.ones(N), np.zeros(N), np.zeros(N)])



@pytest.fixture(scope="module")
def wing_rock_float(tmp_path_factory):
    d = design_of(load_plant_file("wing-rock"))
    lib = tmp_path_factory.mktemp("wr") / "float"
    write_library(generate_library(d, "float"), lib)
    return lib


def _sequence(lib, name="wing_rock"):
    """The replayed samples and the fault samples of the library's rule, appended."""
    f_meas, f_ref = fault_records(PHI, REF, restart=restart_at(lib, name), precision="float")
    return np.vstack([PHI, f_meas]), np.vstack([REF, f_ref])


def _replay(elf, board, lib):
    meas, ref = _sequence(lib)
    return cross.run_pil(elf, [0.2], meas, ref, nu=1, ny=1, board=board)


# ----------------------------------------------------------------------------- determinism
def test_counts_are_deterministic(wing_rock_float, tmp_path):
    counts = []
    for build in ("a", "b"):
        elf = cross.build_pil_image(wing_rock_float, "wing_rock", tmp_path / build, board="mps2-an385")
        for _ in range(2):
            counts.append(instruction_counts(_replay(elf, "mps2-an385", wing_rock_float)))
    first = counts[0]
    # soft float: the count depends on the data, so the samples differ from one another ...
    assert len(set(first.step.tolist())) > 1
    for c in counts[1:]:
        for fn in ("step", "output", "update"):
            assert getattr(c, fn).tolist() == getattr(first, fn).tolist()
        assert c.empty == first.empty


# ----------------------------------------------------------------------------- against the trace
def _trace_lines(log: Path) -> list[int]:
    return [int(m, 16) for m in re.findall(r"^Trace \d+: \S+ \[[0-9a-f]+/([0-9a-f]+)/", log.read_text(), re.M)]


def _return_address(elf: Path, measuring_function: str) -> int:
    """The address after the one blx in the measuring function (from objdump, read here)."""
    dump = subprocess.run([str(_TOOLCHAIN.gcc.with_name("arm-none-eabi-objdump")), "-d", str(elf)],
                          capture_output=True, text=True, check=True).stdout
    body = dump.split(f"<{measuring_function}>:\n", 1)[1].split("\n\n", 1)[0]
    calls = [ln for ln in body.splitlines() if re.search(r"\tblx\t", ln)]
    assert len(calls) == 1, body
    addr, raw = re.match(r"\s*([0-9a-f]+):\t([0-9a-f ]+?)\s*\t", calls[0]).groups()
    return int(addr, 16) + 2 * len(raw.split())


def _entry(elf: Path, name: str) -> int:
    out = subprocess.run([str(_TOOLCHAIN.gcc.with_name("arm-none-eabi-nm")), str(elf)],
                         capture_output=True, text=True, check=True).stdout
    return int(re.search(rf"^([0-9a-f]+) [tT] {name}$", out, re.M).group(1), 16) & ~1


def _count_calls(pcs: list[int], entry: int, ret: int) -> list[int]:
    counts, k = [], 0
    while True:
        try:
            k = pcs.index(entry, k)
        except ValueError:
            return counts
        end = pcs.index(ret, k)
        counts.append(end - k)
        k = end


@pytest.mark.slow
@pytest.mark.parametrize("board", ["mps2-an386", "microbit"])
def test_counts_equal_qemu_trace(wing_rock_float, tmp_path, board):
    elf = cross.build_pil_image(wing_rock_float, "wing_rock", tmp_path / "b", board=board)
    systick = instruction_counts(_replay(elf, board, wing_rock_float))
    meas_all, ref_all = _sequence(wing_rock_float)
    traced_counts(elf, "wing_rock", [0.2], meas_all, ref_all, nu=1, ny=1, dtype=np.float32,
                  board=board, work_dir=tmp_path / "t")
    pcs = _trace_lines(tmp_path / "t" / "trace.log")
    for fn in ("step", "output", "update"):
        traced = _count_calls(pcs, _entry(elf, f"wing_rock_{fn}"), _return_address(elf, f"pil_time_{fn}"))
        assert len(traced) == len(meas_all)
        assert traced == getattr(systick, fn).tolist(), fn
    # the faulted sample takes another path than the good ones
    assert systick.step[N] != systick.step[N - 1]


# ----------------------------------------------------------------------------- independent reading
_INDEPENDENT = r"""
#include <stdint.h>
#include <stdio.h>
#include "wing_rock.h"

#define CSR (*(volatile uint32_t *)0xE000E010UL)
#define RVR (*(volatile uint32_t *)0xE000E014UL)
#define CVR (*(volatile uint32_t *)0xE000E018UL)

static const float phi[@N@] = { @PHI@ };

int main(void)
{
    wing_rock_state s;
    float meas[1] = { 0.2f };
    float ref[3] = { 0.1f, 0.0f, 0.0f };
    float u[1];
    float d[1];
    int k;
    RVR = 0xFFFFFFUL;
    CVR = 0UL;
    CSR = 5UL;
    if (wing_rock_init(&s, meas) != 0) {
        return 1;
    }
    for (k = 0; k < @N@; ++k) {
        uint32_t t0, t1, e0, e1;
        int rc;
        meas[0] = phi[k];
        t0 = CVR;
        rc = wing_rock_step(&s, meas, ref, u, d);
        t1 = CVR;
        e0 = CVR;
        e1 = CVR;
        printf("%d %lu %lu\n", rc, (unsigned long)((t0 - t1) & 0xFFFFFFUL),
               (unsigned long)((e0 - e1) & 0xFFFFFFUL));
    }
    return 0;
}
"""


def test_counts_agree_with_an_independent_systick_reading(wing_rock_float, tmp_path):
    board = get_board("mps2-an386")
    elf = cross.build_pil_image(wing_rock_float, "wing_rock", tmp_path / "pil", board=board)
    tool = instruction_counts(_replay(elf, board, wing_rock_float)).step[:N]
    src = tmp_path / "independent.c"
    src.write_text(_INDEPENDENT.replace("@N@", str(N)).replace(
        "@PHI@", ", ".join(f"{float(np.float32(v)):.9g}f" for v in PHI.ravel())))
    target_dir = codegen_dir() / "target"
    exe = tmp_path / "independent.elf"
    subprocess.run([str(_TOOLCHAIN.gcc), *board.cflags, "-std=c99", "-Os", "-DMPS2_SEMIHOSTING",
                    f"-I{wing_rock_float}", str(src), str(wing_rock_float / "wing_rock.c"),
                    str(target_dir / "common" / "startup.c"), "-T", str(target_dir / "mps2" / "link.ld"),
                    "-nostartfiles", "-Wl,--gc-sections", "--specs=rdimon.specs", "-lm", "-o", str(exe)],
                   check=True, capture_output=True)
    out = subprocess.run([str(_TOOLCHAIN.qemu), "-M", board.name, "-nographic", "-semihosting",
                          "-icount", "shift=10", "-kernel", str(exe)], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    rows = [tuple(int(v) for v in line.split()) for line in out.strip().splitlines()]
    assert len(rows) == N and all(r[0] == 0 for r in rows)
    ticks_per_insn = 2 ** 10 * 25e6 / 1e9            # 1024 ns per instruction at 25 MHz
    independent = [round((r[1] - r[2]) / ticks_per_insn) for r in rows]
    # the reading here also counts what the call costs the caller: the arguments set
    # up (five, one on the stack), the bl, the store of rc: a few instructions more
    diffs = {theirs - int(mine) for mine, theirs in zip(tool, independent)}
    assert len(diffs) == 1 and 1 <= diffs.pop() <= 10, (tool.tolist(), independent)


# ----------------------------------------------------------------------------- cycles
@pytest.mark.parametrize("board, expected", [
    # movs r0, #0 (data processing) + bx lr (branch with pipeline refill)
    ("mps2-an386", (1 + 2, 1 + 4)),      # M4 TRM: 1; 1 + P, P = 1..3
    ("mps2-an385", (1 + 2, 1 + 4)),      # M3 TRM: the same
    ("microbit", (1 + 3, 1 + 3)),        # M0 TRM: 1; BX 3
    ("mps2-an500", (0.5 + 0.5, 2 + 8)),  # M7: dual issue; latency 2, misprediction 8
])
def test_cycles_of_the_empty_call(tmp_path, board, expected):
    elf = cross.build_pil_image(baseline_dir(), "wing_rock_hand", tmp_path / "b", board=board)
    meas = PHI[:2]
    tr = traced_counts(elf, "wing_rock_hand", [0.2], meas, REF[:2], nu=1, ny=1, dtype=np.float32,
                       board=board, work_dir=tmp_path / "t")
    insns = tr["insns"]
    pcs = _trace_lines(tmp_path / "t" / "trace.log")
    calls = calls_of(pcs, symbol_address(elf, _TOOLCHAIN.gcc, "pil_empty_step"), insns)
    # one address, three names: 3 calls in each of the 4 calibration rounds
    assert len(calls) == 12 and all(len(c) == 2 for c in calls)
    mix = executed_mix(calls[:1], insns)
    core = get_board(board).core
    lo = sum(instruction_cycles(core, c, r)[0] * k for (c, r), k in mix.items())
    hi = sum(instruction_cycles(core, c, r)[1] * k for (c, r), k in mix.items())
    assert (lo, hi) == pytest.approx(expected)


def test_estimate_formulas(wing_rock_float, tmp_path):
    board = get_board("mps2-an385")
    elf = cross.build_pil_image(wing_rock_float, "wing_rock", tmp_path / "b", board=board)
    counts = instruction_counts(_replay(elf, board, wing_rock_float))
    meas_all, ref_all = _sequence(wing_rock_float)
    tr = traced_counts(elf, "wing_rock", [0.2], meas_all, ref_all, nu=1, ny=1, dtype=np.float32,
                       board=board)
    t = estimate(counts, tr, board=board, precision="float", samples=N, sample_time=0.002,
                 clock_hz=50e6)
    assert t.step["mean"] == pytest.approx(np.mean(counts.step[:N]))
    assert t.step["max"] == max(counts.step)           # the fault samples are in the maximum
    assert t.fault_step == tuple(counts.step[N:])
    assert t.cycles_low == pytest.approx(t.step["mean"] * t.cpi_low)
    assert t.cycles_high == pytest.approx(t.step["max"] * t.cpi_high)
    assert t.cpu_load_percent == pytest.approx(100 * t.cycles_high / (50e6 * 0.002))
    # the cycle range of a Cortex-M3 step lies between 1 and 5 cycles per instruction
    assert 1.0 <= t.cpi_low < t.cpi_high <= 5.0
    assert sum(t.mix.values()) == sum(len(c) for c in tr["step"])
    d = t.to_dict()
    assert d["instructions_per_step"] == t.step and d["clock_hz"] == 50e6
    assert d["cycles_per_step_estimate"] == {"low": t.cycles_low, "high": t.cycles_high}


@pytest.mark.parametrize("mnemonic, operands, expected", [
    ("adds", "r0, r1, r2", ("alu", 1)),
    ("bic.w", "r0, r0, #4278190080", ("alu", 1)),
    ("ldr", "r4, [r6, #24]", ("load", 1)),
    ("ldr.w", "pc, [sp], #4", ("load_pc", 1)),
    ("ldrd", "r2, r3, [r0]", ("load2", 1)),
    ("str", "r0, [r5, #0]", ("store", 1)),
    ("push", "{r4, r5, r6, lr}", ("store_multiple", 4)),
    ("pop", "{r4, r5, r6, pc}", ("load_multiple_pc", 4)),
    ("ldmia.w", "sp!, {r4, r5, r6, r7, r8, r9, sl, pc}", ("load_multiple_pc", 8)),
    ("beq.n", "242 <x>", ("branch_cond", 1)),
    ("cbz", "r3, 218 <x>", ("branch_cond", 1)),
    ("b.n", "3aa <x>", ("branch", 1)),
    ("bl", "40 <ref_fault>", ("call", 1)),
    ("blx", "r3", ("call", 1)),
    ("bx", "lr", ("return", 1)),
    ("ite", "hi", ("it", 1)),
    ("umull", "r0, r1, r2, r3", ("mul_long", 1)),
    ("sdiv", "r0, r1, r2", ("div", 1)),
    ("vadd.f32", "s15, s14, s15", ("fp_alu", 1)),
    ("vmla.f32", "s15, s14, s8", ("fp_mac", 1)),
    ("vfma.f64", "d7, d6, d5", ("fp_mac_d", 1)),
    ("vmul.f64", "d7, d6, d5", ("fp_mul_d", 1)),
    ("vdiv.f32", "s0, s1, s2", ("fp_div", 1)),
    ("vsqrt.f64", "d0, d1", ("fp_div_d", 1)),
    ("vldr", "s11, [r1]", ("fp_load", 1)),
    ("vldr", "d7, [r0, #8]", ("fp_load_d", 1)),
    ("vstr", "s13, [r4]", ("fp_store", 1)),
    ("vmov", "s15, r0", ("fp_move", 1)),
    ("vmov", "r0, r1, d7", ("fp_move2", 1)),
    ("vmrs", "APSR_nzcv, fpscr", ("fp_move", 1)),
    ("vmov.f32", "s8, #25", ("fp_alu", 1)),
    ("vpush", "{d8-d9}", ("fp_store_multiple", 4)),
    ("vpop", "{s16, s17}", ("fp_load_multiple", 2)),
])
def test_classify(mnemonic, operands, expected):
    assert classify(mnemonic, operands) == expected


def test_disassembly_sizes_match_addresses(tmp_path):
    elf = cross.build_pil_image(baseline_dir(), "wing_rock_hand", tmp_path / "b")
    insns = disassemble(elf, _TOOLCHAIN.gcc)
    step = symbol_address(elf, _TOOLCHAIN.gcc, "wing_rock_hand_step")
    addr = step
    # consecutive instructions of a function: each starts where the one before ends
    # (literal pools end the walk)
    seen = 0
    while addr in insns and insns[addr].function == "wing_rock_hand_step":
        assert insns[addr].size in (2, 4)
        addr += insns[addr].size
        seen += 1
    assert seen > 40


def test_fault_samples_follow_the_recovery_rule(wing_rock_float, tmp_path):
    """The appended samples take the paths the header promises, and the maximum covers them."""
    board = get_board("mps2-an386")
    elf = cross.build_pil_image(wing_rock_float, "wing_rock", tmp_path / "b", board=board)
    res = _replay(elf, board, wing_rock_float)
    counts = instruction_counts(res)
    n_rest = restart_at(wing_rock_float, "wing_rock")
    ok, meas_err, numeric, restarted = 0, 1, 4, 16       # the header's bit flags
    expected = [meas_err]
    if n_rest is not None:
        # N absurd samples: numeric faults, the N-th restarts from the absurd value; then N
        # good ones: numeric faults against the absurd state, the N-th restarts from them
        burst = [numeric] * (n_rest - 1) + [numeric | restarted]
        expected += burst + burst
    expected += [ok]
    assert res.rc[N:].tolist() == expected
    assert res.rc[:N].tolist() == [ok] * N
    tr = traced_counts(elf, "wing_rock", [0.2], *_sequence(wing_rock_float), nu=1, ny=1,
                       dtype=np.float32, board=board)
    t = estimate(counts, tr, board=board, precision="float", samples=N, sample_time=0.001, rc=res.rc)
    assert t.fault_rc == tuple(expected)
    assert t.step["max"] == max(counts.step) >= max(t.fault_step)
    assert t.to_dict()["fault_sample_codes"] == expected
