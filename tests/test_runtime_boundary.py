"""The onboard package never imports torch or the offline package."""
import pathlib
import re
import subprocess
import sys

import hrstereo

_RUNTIME = pathlib.Path(hrstereo.__file__).parent


def test_no_torch_import_in_runtime_sources():
    pattern = re.compile(r"^\s*(import|from)\s+(torch|psmnu)\b", re.M)
    offenders = [str(p) for p in _RUNTIME.rglob("*.py") if pattern.search(p.read_text())]
    offenders += [str(p) for p in (_RUNTIME.parent.parent / "cython_ext").glob("*.pyx")
                  if pattern.search(p.read_text())]
    assert offenders == []


def test_importing_every_runtime_module_loads_no_torch():
    code = (
        "import importlib, pkgutil, sys, hrstereo\n"
        "for m in pkgutil.walk_packages(hrstereo.__path__, 'hrstereo.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = sorted(k for k in sys.modules if k.split('.')[0] in ('torch', 'psmnu'))\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
