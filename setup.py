"""Build the Cython kernels in cython_ext/ into the hrstereo package.

OpenMP is used where the compiler accepts -fopenmp; otherwise the kernels
build serially. Speed comes from the compiler's auto-vectorisation (-O3) of
plain C loops, so the same source builds on x86_64 and aarch64 (Jetson) alike.
The kernels are built for the CPU that compiles them (-march=native, or
-mcpu=native where that is the spelling), as the appliance builds its own;
set HRSTEREO_PORTABLE=1 to build a wheel for other machines.
"""
import glob
import json
import os
import platform
import sys
import tempfile

import numpy as np
from Cython.Build import cythonize
from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


def _accepts(compiler, flag):
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "f.c")
        with open(path, "w") as f:
            f.write("int main(void){return 0;}\n")
        try:
            compiler.compile([path], output_dir=tmp, extra_postargs=[flag])
        except Exception:
            return False
    return True


def _has_openmp(compiler):
    src = "#include <omp.h>\nint main(void){return omp_get_max_threads() > 0 ? 0 : 1;}\n"
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "omp.c")
        with open(path, "w") as f:
            f.write(src)
        try:
            objs = compiler.compile([path], output_dir=tmp, extra_postargs=["-fopenmp"])
            compiler.link_executable(objs, os.path.join(tmp, "omp"), extra_postargs=["-fopenmp"])
        except Exception:
            return False
    return True


class BuildExt(build_ext):
    def build_extensions(self):
        if self.compiler.compiler_type == "msvc":
            flags, link = ["/O2", "/openmp"], []
        else:
            flags = ["-O3", "-fno-math-errno", "-fno-trapping-math"]
            if os.environ.get("HRSTEREO_PORTABLE") != "1":
                # probe lazily: gcc on x86 warns about -mcpu even when only asked
                native = next((f for f in ("-march=native", "-mcpu=native")
                               if _accepts(self.compiler, f)), None)
                flags += [native] if native else []
            # Bands are a few dozen entries: 512-bit vectors would leave most of a
            # band to the scalar remainder, so cap the width where the flag exists.
            if _accepts(self.compiler, "-mprefer-vector-width=256"):
                flags.append("-mprefer-vector-width=256")
            # Python's own CFLAGS carry -fwrapv, which CPython needs and these kernels do not:
            # with it gcc must allow for int indices that wrap, and vectorises some loops
            # worse. And short hot loops run at the speed of where they happen to start, so
            # they start on 32 bytes. At 4K on 2 threads (bench/sgbmp_kernels.py): the
            # pre-filter 0.017-0.023 s with Python's flags (two builds), 0.010 s with both;
            # the block cost 0.59 s with Python's flags or both, 0.92 s unaligned without -fwrapv.
            for flag in ("-fno-wrapv", "-falign-loops=32"):
                if _accepts(self.compiler, flag):
                    flags.append(flag)
            link = []
            if _has_openmp(self.compiler):
                flags.append("-fopenmp")
                link.append("-fopenmp")
            else:
                print("hrstereo: OpenMP not available, building serial kernels", file=sys.stderr)
        for ext in self.extensions:
            ext.extra_compile_args = flags
            ext.extra_link_args = link
        super().build_extensions()
        # what `hrstereo info` reports: how these kernels were built
        info = {"compile_flags": flags, "link_flags": link, "compiler": self.compiler.compiler_type,
                "machine": platform.machine(), "portable": os.environ.get("HRSTEREO_PORTABLE") == "1"}
        # into the build and beside the sources (an in-place build copies only the extensions)
        for folder in (os.path.join(self.build_lib, "hrstereo"),
                       self.get_finalized_command("build_py").get_package_dir("hrstereo")):
            os.makedirs(folder, exist_ok=True)
            with open(os.path.join(folder, "_build.json"), "w") as f:
                json.dump(info, f, indent=1)


def _ext(name):
    return Extension(
        f"hrstereo.{name}",
        [f"cython_ext/{name}.pyx"],
        depends=sorted(glob.glob("cython_ext/*.h")),  # a changed header rebuilds the kernels
        include_dirs=[np.get_include(), "cython_ext"],
        define_macros=[("NPY_NO_DEPRECATED_API", "NPY_1_7_API_VERSION")],
    )


KERNELS = ["_sgbmp", "_filters", "_confidence"]

setup(
    ext_modules=cythonize(
        [_ext(k) for k in KERNELS],
        compiler_directives={"language_level": 3, "boundscheck": False, "wraparound": False,
                             "cdivision": True, "initializedcheck": False},
    ),
    cmdclass={"build_ext": BuildExt},
)
