"""The shape of the code that the features build on: no import circle, short kernel signatures,
references to the project's own documents only."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ensemble", "kernels")
# the stage-2 kernels (the compiled time loop and what it calls)
STAGE2 = ("stepper", "assembly", "verification", "solve", "lattice", "records")
MAX_PARAMETERS = 20


def _module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, modules: set[str], root: Path = ROOT) -> set[str]:
    """Every package module that ``path`` imports, at module level or inside a function."""
    name = _module_name(path, root)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            # the module itself, or the package a name was taken from
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def test_no_import_circle():
    """No module reaches itself through imports, counting imports inside functions."""
    files = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.py")]
    modules = {_module_name(p) for p in files}
    graph = {_module_name(p): _imports(p, modules) for p in files}
    assert graph["ensemble.compaction"] >= {"ensemble.errors", "kernels.stepper"}  # the parse works
    # a package's __init__ importing its own submodules is how packages work, not a circle
    for mod, deps in graph.items():
        graph[mod] = {d for d in deps if not mod.startswith(d + ".") and not d.startswith(mod + ".")}
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycles.append(path[path.index(d):] + [d] if d in path else [m, d])
            elif d not in state:
                visit(d, [*path, d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, f"import circles: {cycles}"


def test_the_check_finds_a_circle(tmp_path):
    """The circle test above can fail: two modules that import each other are found, also through
    an import inside a function and a relative import."""
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "a.py").write_text("from pkg.b import f\n")
    (tmp_path / "pkg" / "b.py").write_text("def f():\n    from pkg import a\n")
    (tmp_path / "pkg" / "c.py").write_text("from .a import x\n")
    files = list((tmp_path / "pkg").rglob("*.py"))
    modules = {_module_name(p, tmp_path) for p in files}
    assert _imports(tmp_path / "pkg" / "a.py", modules, tmp_path) == {"pkg.b"}
    assert _imports(tmp_path / "pkg" / "b.py", modules, tmp_path) == {"pkg.a", "pkg"}
    assert _imports(tmp_path / "pkg" / "c.py", modules, tmp_path) == {"pkg.a"}


def test_stage2_kernel_signatures_are_short():
    """Kernels take named records, not long positional lists (kernels/records.py)."""
    long = []
    for mod in STAGE2:
        for node in ast.walk(ast.parse((ROOT / "kernels" / f"{mod}.py").read_text())):
            if isinstance(node, ast.FunctionDef) and len(node.args.args) > MAX_PARAMETERS:
                long.append(f"{mod}.{node.name}: {len(node.args.args)}")
    assert not long, long


def test_code_cites_only_documents_of_the_repository():
    """Every ``*.md`` a docstring or comment names exists in the repository."""
    missing = []
    for pkg in (*PACKAGES, "tests", "benchmarks"):
        for p in (ROOT / pkg).rglob("*.py"):
            for ref in re.findall(r"[A-Za-z0-9_./-]+\.md\b", p.read_text()):
                if not (ROOT / ref).exists():
                    missing.append(f"{p.relative_to(ROOT)}: {ref}")
    assert not missing, missing
