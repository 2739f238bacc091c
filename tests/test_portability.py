"""The kernels build for a Jetson unchanged: no x86 intrinsics, and the generated C compiles
for aarch64 (Orin's Cortex-A78AE) with its loops vectorised for NEON.

The cross compiler is Debian's gcc-aarch64-linux-gnu; where it is absent the build check skips.
"""
import re
import shutil
import subprocess
import sysconfig
from pathlib import Path

import numpy as np
import pytest

_EXT = Path(__file__).resolve().parent.parent / "cython_ext"
_CROSS = "aarch64-linux-gnu-gcc"
#: what Orin's cores are, as the appliance's own build would say with -mcpu=native
_ORIN = "-mcpu=cortex-a78ae"


def test_the_kernels_use_no_x86_intrinsics():
    sources = [*_EXT.glob("*.pyx"), *_EXT.glob("*.h")]
    assert sources
    pattern = re.compile(r"[a-z]*intrin\.h|\b_mm\d*_|__m(128|256|512)|arm_neon\.h")
    offenders = [f"{p.name}: {m.group(0)}" for p in sources for m in pattern.finditer(p.read_text())]
    assert offenders == []


@pytest.fixture(scope="module")
def cross():
    if shutil.which(_CROSS) is None:
        pytest.skip(f"{_CROSS} not installed (apt-get install gcc-aarch64-linux-gnu)")
    return _CROSS


@pytest.fixture(scope="module")
def built(cross, tmp_path_factory):
    """name -> the cross compiler's run on that kernel's generated C (the object beside it),
    with gcc's report of the loops it vectorised; each kernel compiled once."""
    out, runs = tmp_path_factory.mktemp("aarch64"), {}

    def build(name):
        src = _EXT / f"{name}.c"
        if not src.is_file():
            pytest.skip(f"{src} not generated yet (the build makes it)")
        if name not in runs:
            runs[name] = subprocess.run(
                [cross, "-O3", _ORIN, "-fopenmp", "-fno-math-errno", "-fno-trapping-math",
                 "-fPIC", "-c", str(src), "-I", sysconfig.get_paths()["include"],
                 "-I", np.get_include(), "-I", str(_EXT), "-w", "-fopt-info-vec-optimized-missed",
                 "-o", str(out / f"{name}.o")], capture_output=True, text=True)
        return runs[name], out / f"{name}.o"
    return build


@pytest.mark.slow
@pytest.mark.parametrize("name", ["_sgbmp", "_filters", "_confidence"])
def test_each_kernel_compiles_for_aarch64(built, name):
    r, obj = built(name)
    assert r.returncode == 0, r.stderr[-2000:]
    head = obj.read_bytes()[:20]
    assert head[:4] == b"\x7fELF" and int.from_bytes(head[18:20], "little") == 183  # EM_AARCH64


def _vectorised_lines(report, what="optimized: loop vectorized"):
    found = {}
    for m in re.finditer(r"(_sgbmp_\w+\.h):(\d+):\d+: " + what, report):
        found.setdefault(m.group(1), set()).add(int(m.group(2)))
    return found


@pytest.mark.slow
def test_the_matcher_module_vectorises_its_loops_for_neon(built):
    # The probes below compile each loop alone; inlined into the module, with its callers'
    # aliasing and its loop nests around them, a loop can stay scalar (the uniqueness
    # test's search once did, unseen by its probe). So the module's own report is checked.
    r, _ = built("_sgbmp")
    assert r.returncode == 0, r.stderr[-2000:]
    found = _vectorised_lines(r.stderr)
    # each loop is inlined into several callers (the path step 24 times); every copy must
    # vectorise, so none may be reported missed
    scalar = _vectorised_lines(r.stderr, "missed: couldn't vectorize loop")
    checks = (("_sgbmp_path.h", _path_loops()), ("_sgbmp_loops.h", _inner_loops()))
    missing = [k for h, loops in checks for k, line in loops.items()
               if line not in found.get(h, set())]
    assert missing == [], (missing, found)
    partly = [k for h, loops in checks for k, line in loops.items()
              if line in scalar.get(h, set())]
    assert partly == [], (partly, scalar)


def _vectorised(cross, tmp_path, calls):
    """The lines of each header that gcc reports as vectorised loops, from a probe that
    instantiates ``calls`` (C function definitions)."""
    probe = tmp_path / "probe.c"
    probe.write_text('#include "_sgbmp_loops.h"\n' + calls)
    r = subprocess.run([cross, "-O3", _ORIN, "-fno-math-errno", "-fno-trapping-math",  # setup.py's
                        "-fopt-info-vec-optimized", "-c", str(probe),
                        "-I", str(_EXT), "-o", str(tmp_path / "probe.o")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    return _vectorised_lines(r.stderr), r.stderr


def _line_of(header, text, after):
    lines = (_EXT / header).read_text().splitlines()
    start = next(i for i, l in enumerate(lines) if after in l)
    return next(i + 1 for i in range(start, len(lines)) if text in lines[i])


def _distinct(loops):
    # two names on one line would leave a loop unchecked (an anchor that moved once did)
    assert len(set(loops.values())) == len(loops), loops
    return loops


def _path_loops():
    """{what: line} of the path template's loops that must vectorise."""
    path = "_sgbmp_path.h"
    # the recursion's lanes, reading the neighbour in place, and the copy of a far band and
    # the lanes that read it; the saturating sums into S (of one direction and of three)
    # and the stored sum of the two horizontal directions
    return _distinct({"path step, masked": _line_of(path, "HS_LANES(j) {",
                                          "const HS_T i0 = (HS_T)(shift + c), c0 = (HS_T)c;"),
            "copy of a far band": _line_of(path, "HS_CHUNKS(c, hi_i - lo_i)", "Bands far apart"),
            "path step, inside both bands": _line_of(path, "HS_LANES(j) {",
                                                     "#pragma GCC unroll 1"),
            "path step, far apart": _line_of(path, "HS_LANES(j) {",
                                             "for (int i = hi_i - lo_p + 1;"),
            "sum into S": _line_of(path, "for (int i = 0; i < n; i++)", "(b == NULL)"),
            "sum of three into S": _line_of(path, "} else {", "HS_FN(hs_add_sat3)") + 1,
            "horizontal sum, chunked": _line_of(path, "HS_CHUNKS(c, n) {",
                                                "HS_FN(hs_store_sum2)"),
            "horizontal sum at a row's end": _line_of(path, "for (int i = 0; i < n; i++)",
                                                      "HS_FN(hs_store_sum2)")})


def _inner_loops():
    """{what: line} of the other header loops that must vectorise."""
    h = "_sgbmp_loops.h"
    # the Birchfield-Tomasi costs of both shifts, the sliding window sums, the scaled store
    # of the block costs, the band ranges, the pre-filter's planes and derivative, the
    # range dilation's spans, the exponentials of the prior's walks, the sub-pixel fit, and
    # the winner's search (its least, and its chunks' least) and the uniqueness test's least
    return _distinct({"pixel cost": _line_of(h, "for (int j = 0; j < HS_BT_CHUNK; j++)", "if (k < cn) {"),
            "pixel cost, shifted": _line_of(h, "for (int j = 0; j < HS_BT_CHUNK; j++)",
                                            "} else {"),
            "window sums": _line_of(h, "HS_FOR_CHUNKS(i, n)", "static inline void hs_slide_u16("),
            "window sums, 32-bit": _line_of(h, "HS_FOR_CHUNKS(i, n)",
                                            "static inline void hs_slide_i32("),
            "scaled store": _line_of(h, "for (int i = 0; i < n; i++)",
                                     "static inline int hs_store_scaled("),
            "band ranges": _line_of(h, "for (int x = 0; x < W; x++)", "/* guided */"),
            "RGB planes": _line_of(h, "if (cn == 3)", "static inline void hs_channel("),
            "derivative": _line_of(h, "for (int x = 1; x < W - 1; x++)",
                                   "static inline void hs_sobel_x("),
            "window hull's spans": _line_of(h, "for (int x = 0; x + p < n; x++)",
                                            "static inline void hs_window_hull("),
            "prior's exponentials": _line_of(h, "for (int x = 0; x < W; x++)",
                                             "static inline void hs_prior_starts("),
            "sub-pixel fit": _line_of(h, "for (int x = 0; x < W; x++)",
                                      "static inline void hs_subpixel_row("),
            "winner's least": _line_of(h, "for (int i = 0; i < n; i++)",
                                       "static inline int hs_argmin_u16("),
            "its chunks' least": _line_of(h, "HS_LANES(j)", "static inline int hs_argmin_u16("),
            "least below the winner": _line_of(h, "for (int i = 0; i < best - 1; i++)",
                                               "static inline int hs_min_apart_u16("),
            "least above it": _line_of(h, "for (int i = best + 2; i < n; i++)",
                                       "static inline int hs_min_apart_u16(")})


@pytest.mark.parametrize("bits", [16, 32])
def test_the_path_loops_vectorise_for_neon(cross, tmp_path, bits):
    # the template is included once for each width, so each is probed alone
    t = f"uint{bits}_t"
    found, err = _vectorised(cross, tmp_path,
                             f"int step(const uint16_t *C, const {t} *Lq, {t} *tmp, {t} *Lp, int n)"
                             f" {{ return hs_path_step_u{bits}(C, 0, n, Lq, 0, n, 0, 90, 700, 6000,"
                             f" tmp, Lp); }}\n"
                             f"void sat(uint16_t *S, const {t} *a, const {t} *b, const {t} *c,"
                             f" int n) {{ hs_add_sat3_u{bits}(S, a, b, c, n); }}\n"
                             f"void sum2(uint16_t *S, const {t} *a, const {t} *b, int n)"
                             f" {{ hs_store_sum2_u{bits}(S, a, b, n, 1 << 20); }}\n")
    path = "_sgbmp_path.h"
    wanted = _path_loops()
    missing = [k for k, line in wanted.items() if line not in found.get(path, set())]
    assert missing == [], (missing, found, err[-3000:])


def test_the_inner_loops_vectorise_for_neon(cross, tmp_path):
    # every other loop function of the header, instantiated, with gcc's own report
    found, err = _vectorised(cross, tmp_path,
                             "void bt(uint16_t *o, const uint8_t *v, const uint8_t *v0, const uint8_t *v1,"
                             " const uint8_t *u, const uint8_t *u0, const uint8_t *u1, int n)"
                             " { hs_bt_cost(o, v, v0, v1, 100, u, u0, u1, 50, 6, 3, n); }\n"
                             "void slide(uint16_t *o, const uint16_t *p, const uint16_t *a,"
                             " const uint16_t *b, int n) { hs_slide_u16(o, p, a, b, n); }\n"
                             "void slide32(int32_t *o, const int32_t *p, const uint16_t *a,"
                             " const uint16_t *b, int n) { hs_slide_i32(o, p, a, b, n); }\n"
                             "int store(uint16_t *o, const int32_t *a, int n)"
                             " { return hs_store_scaled(o, a, 0.25f, n); }\n"
                             "void band(const float *y, const float *s, int32_t *lo, int32_t *hi, int W)"
                             " { hs_band_row(y, s, 1, 3.0, 128, 0, 1024, 2000.0, W, lo, hi); }\n"
                             "void plane(const uint8_t *r, uint8_t *o, int W) { hs_channel(r, 3, 1, W, o); }\n"
                             "void sobel(const uint8_t *a, const uint8_t *b, const uint8_t *c, uint8_t *o,"
                             " int W) { hs_sobel_x(a, b, c, W, 31, o); }\n"
                             "void hull(int32_t *A, int32_t *B, int32_t *a, int32_t *b, int n)"
                             " { hs_window_hull(A, B, a, b, n, 3); }\n"
                             "void starts(const float *y, const float *s, const int32_t *lo,"
                             " const int32_t *hi, int W, double *u, double *d, double *r,"
                             " int32_t *f, int32_t *l)"
                             " { hs_prior_starts(y, s, lo, hi, 0.1, W, u, d, r, f, l); }\n"
                             "void sub(const int32_t *w, const float *a, const float *b,"
                             " const float *c, int W, int16_t *o)"
                             " { hs_subpixel_row(w, a, b, c, -(1 << 30), -16, W, o); }\n"
                             "int argmin(const uint16_t *a, int n) { return hs_argmin_u16(a, n); }\n"
                             "int apart(const uint16_t *a, int n, int b)"
                             " { return hs_min_apart_u16(a, n, b); }\n")
    h = "_sgbmp_loops.h"
    wanted = _inner_loops()
    missing = [k for k, line in wanted.items() if line not in found.get(h, set())]
    assert missing == [], (missing, found, err[-3000:])
