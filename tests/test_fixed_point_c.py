"""A literal C transcription of docs/fixed_point.md, compiled with gcc (UBSan on), must agree
bit for bit with the Python reference FixedPointCore on random and saturating input sequences."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from twsbr.fuzzy.fixed_point import FixedPointProgram, reference_vectors
from twsbr.fuzzy.lut import compile_lut
from twsbr.fuzzy.presets import preset

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")

C_CORE = r"""
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include "consts.h"

#define RS(x, s) ((s) > 0 ? (((x) + ((__typeof__(x))1 << ((s) > 0 ? (s) - 1 : 0))) >> (s)) : (x))
#define SAT(x, lo, hi) ((x) < (lo) ? (lo) : ((x) > (hi) ? (hi) : (x)))

static int32_t I; static int8_t sat; static int32_t vf; static int32_t pos;
static int16_t th_prev; static int32_t df; static uint8_t first;

void twsbr_control_reset(void) { I = 0; sat = 0; vf = 0; pos = 0; th_prev = 0; df = 0; first = 1; }

static uint8_t search(const int16_t *bp, uint8_t n, int16_t q) {
    uint8_t lo = 0, hi = n - 1;
    while (hi - lo > 1) { uint8_t mid = (lo + hi) >> 1; if (bp[mid] <= q) lo = mid; else hi = mid; }
    return lo;
}

static uint16_t fraction(const int16_t *bp, const uint16_t *rcp, uint8_t i, int16_t q, int rsh) {
    uint32_t t = (uint32_t)(q - bp[i]) * rcp[i] + (rsh > 0 ? (1UL << (rsh - 1)) : 0);
    uint32_t f = t >> rsh;
    return f > 256 ? 256 : (uint16_t)f;
}

int16_t twsbr_control_step(int16_t theta, int16_t omega, int16_t speed) {
    int16_t d;
    if (TWSBR_DE_SOURCE == 0) {
        d = omega;
    } else {
        if (first) th_prev = theta;
        int32_t dth = (int32_t)theta - th_prev;
        int32_t raw = SAT(RS(dth * TWSBR_DTH_M, TWSBR_DTH_SH), -32768, 32767);
        df += (TWSBR_ALPHA_D * (raw * 16 - df) + 128) >> 8;
        d = (int16_t)SAT((df + 8) >> 4, -32768, 32767);
        th_prev = theta;
    }
    first = 0;
    int16_t qe = (int16_t)SAT(RS((int32_t)theta * TWSBR_KP_M, TWSBR_KP_SH), TWSBR_E_LO, TWSBR_E_HI);
    int16_t qd = (int16_t)SAT(RS((int32_t)d * TWSBR_KD_M, TWSBR_KD_SH), TWSBR_D_LO, TWSBR_D_HI);
    uint8_t ie = search(twsbr_bp_e, TWSBR_E_N, qe), jd = search(twsbr_bp_d, TWSBR_D_N, qd);
    uint16_t fe = fraction(twsbr_bp_e, twsbr_rcp_e, ie, qe, TWSBR_E_RSH);
    uint16_t fd = fraction(twsbr_bp_d, twsbr_rcp_d, jd, qd, TWSBR_D_RSH);
    int k = ie * TWSBR_D_N + jd;
    int16_t a = twsbr_table[k], b = twsbr_table[k + 1];
    int16_t c = twsbr_table[k + TWSBR_D_N], dd = twsbr_table[k + TWSBR_D_N + 1];
    int16_t r0 = a + (((int32_t)(int16_t)(b - a) * fd + 128) >> 8);
    int16_t r1 = c + (((int32_t)(int16_t)(dd - c) * fd + 128) >> 8);
    int16_t v = r0 + (((int32_t)(int16_t)(r1 - r0) * fe + 128) >> 8);
    int32_t uF = (int32_t)v * (1 << (8 - TWSBR_VALUE_SHIFT));
    int32_t uI = 0;
    if (TWSBR_KI_M != 0) {
        int skip = TWSBR_AW_CONDITIONAL && ((sat > 0 && theta > 0) || (sat < 0 && theta < 0));
        if (!skip) I = SAT(I + theta, -TWSBR_I_MAX, TWSBR_I_MAX);
        int64_t p = (int64_t)I * TWSBR_KI_M;
        uI = (int32_t)SAT(RS(p, TWSBR_KI_SH), -(int64_t)TWSBR_UI_MAX, (int64_t)TWSBR_UI_MAX);
    }
    int32_t uV = 0;
    if (TWSBR_KV_M != 0 || TWSBR_KX_M != 0) {
        vf += (TWSBR_ALPHA_V * ((int32_t)speed * 16 - vf) + 128) >> 8;
        pos = SAT(pos + speed, -TWSBR_P_MAX, TWSBR_P_MAX);
        int64_t px = (int64_t)pos * TWSBR_KX_M;
        uV = RS(vf * TWSBR_KV_M, TWSBR_KV_SH) + (int32_t)RS(px, TWSBR_KX_SH);
        uV = SAT(uV, -TWSBR_UV_MAX, TWSBR_UV_MAX);
    }
    int32_t s = uF + uI + uV;
    int32_t ur = (s + 128) >> 8;
    if (ur > 255) { sat = 1; return 255; }
    if (ur < -255) { sat = -1; return -255; }
    sat = 0;
    return (int16_t)ur;
}

int main(void) {
    char line[128];
    while (fgets(line, sizeof line, stdin)) {
        if (line[0] == 'R') { twsbr_control_reset(); continue; }
        int t, w, v;
        if (sscanf(line, "%d %d %d", &t, &w, &v) == 3) printf("%d\n", twsbr_control_step(t, w, v));
    }
    return 0;
}
"""


def _header(program: FixedPointProgram) -> str:
    lines = []
    for k, v in program.c_constants().items():
        if k == "TWSBR_RATE_HZ":
            continue
        lines.append(f"#define {k} ({int(v)}L)")
    arr = program.c_arrays()
    for name in ("twsbr_bp_e", "twsbr_bp_d", "twsbr_table"):
        lines.append(f"static const int16_t {name}[] = {{{', '.join(str(x) for x in arr[name])}}};")
    for name in ("twsbr_rcp_e", "twsbr_rcp_d"):
        lines.append(f"static const uint16_t {name}[] = {{{', '.join(str(x) for x in arr[name])}}};")
    return "\n".join(lines) + "\n"


def _run_c(tmp_path, program, vec) -> np.ndarray:
    (tmp_path / "consts.h").write_text(_header(program))
    (tmp_path / "core.c").write_text(C_CORE)
    exe = tmp_path / "core"
    subprocess.run(["gcc", "-std=gnu11", "-O2", "-Wall", "-Werror", "-Wno-unused-function",
                    "-fsanitize=undefined", "-fno-sanitize-recover=all", "-I", str(tmp_path),
                    str(tmp_path / "core.c"), "-o", str(exe)], check=True, capture_output=True, text=True)
    ticks, batch = vec["u"].shape
    lines = []
    for b in range(batch):
        lines.append("R")
        lines += [f"{vec['theta'][k, b]} {vec['omega'][k, b]} {vec['speed'][k, b]}" for k in range(ticks)]
    out = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
    return np.array(out.stdout.split(), dtype=np.int64).reshape(batch, ticks).T


@pytest.mark.parametrize("name,changes", [
    ("pd7x7", {}),
    ("sugeno7x7", {}),
    ("paper", {}),
    ("paper", {"de_source": "difference", "anti_windup": "clamp", "speed": {"Kv": 300.0, "Kx": 20.0}}),
    ("pd7x7", {"Ki": 400.0, "integral_limit": 100.0, "speed": {"limit": 120.0, "tau": 0.0}}),
])
def test_c_transcription_matches_python_bit_for_bit(tmp_path, name, changes):
    desc = preset(name).replace(**changes)
    lut, _ = compile_lut(desc, size=9, check_points=100) if desc.fis.kind == "mamdani" else compile_lut(desc, check_points=100)
    program = FixedPointProgram.from_description(desc, lut)
    vec = reference_vectors(program, ticks=3000, batch=3, seed=7)
    u_c = _run_c(tmp_path, program, vec)
    assert np.array_equal(u_c, vec["u"])
    # the sequences exercise saturation on both sides and the interior
    assert (vec["u"] == 255).any() and (vec["u"] == -255).any() and (np.abs(vec["u"]) < 200).mean() > 0.1
