"""Build the Cython kernels in cython_ext/ into the hrstereo package.

OpenMP is used where the compiler accepts -fopenmp; otherwise the kernels
build serially. Optimisation relies on portable auto-vectorisation (-O3), so
the same source builds on x86_64 and aarch64 (Jetson) alike.
"""
import os
import sys
import tempfile

import numpy as np
from Cython.Build import cythonize
from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext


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
            if os.environ.get("HRSTEREO_NATIVE") == "1":
                flags.append("-march=native")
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


def _ext(name):
    return Extension(
        f"hrstereo.{name}",
        [f"cython_ext/{name}.pyx"],
        include_dirs=[np.get_include()],
        define_macros=[("NPY_NO_DEPRECATED_API", "NPY_1_7_API_VERSION")],
    )


KERNELS = ["_sgbmp"] + (["_filters"] if os.path.exists("cython_ext/_filters.pyx") else [])

setup(
    ext_modules=cythonize(
        [_ext(k) for k in KERNELS],
        compiler_directives={"language_level": 3, "boundscheck": False, "wraparound": False,
                             "cdivision": True, "initializedcheck": False},
    ),
    cmdclass={"build_ext": BuildExt},
)
