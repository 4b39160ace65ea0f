"""The kernels compiled without a CPython wrapper (kernels._jit.compiled_only) are never called from
Python: calling one crashes the interpreter (numba/numba#2541) instead of raising. Python code
reaches one only through kernels._jit.python_entry, and this test reads every Python file of the
package, its tests and its benchmarks for any other mention of one outside compiled code.
"""

import ast
import importlib
import pathlib

import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

from kernels._jit import python_entry

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODULES = [p.stem for p in (ROOT / "kernels").glob("*.py") if not p.stem.startswith("__")]
JIT_DECORATORS = ("njit", "kernel", "compiled_only")


def _compiled_only():
    """name -> module of every kernel compiled without the CPython wrapper."""
    out = {}
    for name in MODULES:
        mod = importlib.import_module(f"kernels.{name}")
        for attr, value in vars(mod).items():
            if isinstance(value, CPUDispatcher) and value.__module__ == mod.__name__:
                if value.targetoptions.get("no_cpython_wrapper"):
                    out[attr] = name
    return out


def _python_mentions(path, names):
    """(line, name) of each mention of ``names`` in ``path`` outside a jitted function's body and
    not as the argument of ``python_entry(...)``; imports count (a name imported is a name used)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    allowed = set()  # nodes that are python_entry's argument
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", "")) == "python_entry":
            allowed.update(id(a) for a in node.args)

    def visit(node, in_jit):
        if isinstance(node, ast.FunctionDef):
            decos = [ast.unparse(d) for d in node.decorator_list]
            in_jit = in_jit or any(d.split("(")[0].split(".")[-1] in JIT_DECORATORS for d in decos)
        if id(node) in allowed:
            return
        if not in_jit:
            name = None
            if isinstance(node, ast.Name):
                name = node.id
            elif isinstance(node, ast.Attribute):
                name = node.attr
            elif isinstance(node, ast.alias) and path.parent.name != "kernels":
                name = node.name.split(".")[-1]
            if name in names:
                found.append((getattr(node, "lineno", 0), name))
        for child in ast.iter_child_nodes(node):
            visit(child, in_jit)

    visit(tree, False)
    return found


def test_the_list_is_not_empty():
    # the scan below must have something to look for: most private kernels are compiled-only
    assert len(_compiled_only()) > 40


def test_public_kernels_keep_their_wrapper():
    # a name without a leading underscore is the kernels' API, which a user may call from Python
    # (a notebook plotting a bar law): only private kernels may be compiled-only
    public = sorted(f"kernels.{m}.{n}" for n, m in _compiled_only().items() if not n.startswith("_"))
    assert not public, f"public kernels compiled without the CPython wrapper: {public}"


def test_no_python_code_calls_a_compiled_only_kernel():
    names = _compiled_only()
    bad = []
    for folder in ("kernels", "ensemble", "tests", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.name == "test_jit.py":
                continue
            for line, name in _python_mentions(path, names):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {name} (kernels.{names[name]})")
    assert not bad, "compiled-only kernels named in Python code (use kernels._jit.python_entry):\n" + "\n".join(bad)


def test_the_scan_catches_a_mention(tmp_path):
    # a planted call from Python, beside an allowed one and one inside a jitted function
    src = tmp_path / "probe.py"
    src.write_text(
        "from kernels._jit import python_entry, kernel\n"
        "from kernels import stepper\n"
        "def f(a, b):\n"
        "    python_entry(stepper._copy_2d)(a, b)\n"
        "    stepper._copy_2d(a, b)\n"
        "@kernel\n"
        "def g(a, b):\n"
        "    stepper._copy_2d(a, b)\n"
    )
    assert _python_mentions(src, {"_copy_2d"}) == [(5, "_copy_2d")]


def test_python_entry_runs_the_kernel():
    from kernels import stepper

    assert "_copy_2d" in _compiled_only()
    src = np.arange(6.0).reshape(3, 2)
    dst = np.zeros_like(src)
    python_entry(stepper._copy_2d)(dst, src)
    assert np.array_equal(dst, src)
    # memoized: one twin per kernel
    assert python_entry(stepper._copy_2d) is python_entry(stepper._copy_2d)


@pytest.mark.parametrize("name", ["run_steps", "lattice_edges"])
def test_entry_points_keep_their_wrapper(name):
    # what ensemble/ calls from Python is compiled with the CPython wrapper
    assert name not in _compiled_only()
