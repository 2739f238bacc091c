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


#: each part of the runtime may import only the parts of a lower rank (docs: DESIGN's layout)
_RANK = {"errors": 0, "log": 0, "__init__": 0, "_sgbmp": 0, "_filters": 0, "_confidence": 0,
         "checks": 0.5,
         "io": 1, "sgbmp": 1, "synthetic": 1,
         "camera": 2, "trigger": 2, "guidance": 2,
         "pipeline": 3,
         "eval": 4, "service": 4, "cluster": 4,
         "demo": 5,
         "cli": 6}


def _imports(path):
    """The top-level runtime parts that ``path`` imports (relative or absolute)."""
    import ast
    rel = path.relative_to(_RUNTIME)
    here = list(rel.parts[:-1])
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.level:
            base = here[:len(here) - node.level + 1]
            target = base + (node.module.split(".") if node.module else [])
            yield from ([target[0]] if target else [a.name for a in node.names])
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("hrstereo."):
            yield node.module.split(".")[1]
        elif isinstance(node, ast.Import):
            yield from (a.name.split(".")[1] for a in node.names
                        if a.name.startswith("hrstereo."))


def test_imports_only_go_down():
    upward = []
    for path in _RUNTIME.rglob("*.py"):
        rel = path.relative_to(_RUNTIME)
        part = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        for target in _imports(path):
            target = "__init__" if target == "__version__" else target
            if target != part and _RANK.get(target, 99) >= _RANK[part]:
                upward.append(f"{rel} imports {target}")
    assert upward == []
