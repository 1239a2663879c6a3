"""The package tree shows the pipeline: each stage imports only itself and the stages below it.

Every `import` of a har_utils module counts, at module level or inside a function, so an import
hidden in a function to dodge a cycle fails here too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import har_utils

PACKAGE = Path(har_utils.__file__).resolve().parent
# Bottom to top. A stage may import any stage listed before it; the top level (cli, the facade) all.
STAGES = ["core", "sim", "capture", "perception", "importers", "evaluation", "models", "experiments", "live"]
RANK = {s: i for i, s in enumerate(STAGES)}
TOP = len(STAGES)


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def stage_of(module: str) -> int:
    parts = module.split(".")
    return RANK.get(parts[1], TOP) if len(parts) > 1 else TOP


def imported_modules(path: Path) -> set[str]:
    """har_utils modules `path` imports (absolute names), anywhere in the file."""
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "har_utils"}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target.split(".")[0] != "har_utils":
                continue
            for alias in node.names:  # `from pkg import module` imports the module
                sub = f"{target}.{alias.name}"
                out.add(sub if _is_module(sub) else target)
    return {m for m in out if m != me}


def _is_module(name: str) -> bool:
    rel = Path(*name.split(".")[1:])
    return (PACKAGE / rel).with_suffix(".py").is_file() or (PACKAGE / rel / "__init__.py").is_file()


def graph() -> dict[str, set[str]]:
    return {module_name(p): imported_modules(p) for p in sorted(PACKAGE.rglob("*.py"))}


def test_every_stage_imports_only_the_stages_below_it():
    upward = [
        f"{m} (stage {STAGES[stage_of(m)] if stage_of(m) < TOP else 'top'}) imports {d}"
        for m, deps in graph().items()
        for d in sorted(deps)
        if stage_of(d) > stage_of(m) and d != "har_utils"
    ]
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_no_import_cycles():
    g = graph()
    state: dict[str, int] = {}
    cycles = []

    def visit(m, path):
        state[m] = 1
        for d in sorted(g.get(m, ())):
            if d not in g or d == "har_utils" or m == "har_utils":
                continue
            if state.get(d) == 1:
                cycles.append(" -> ".join(path[path.index(d) :] + [d]))
            elif d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in g:
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_rule_sees_a_violation(tmp_path, monkeypatch):
    """The checks themselves catch an upward import and a cycle (a test that cannot fail is no test)."""
    fake = {"har_utils.core.a": {"har_utils.models.b"}, "har_utils.models.b": {"har_utils.core.a"}}
    assert stage_of("har_utils.core.a") < stage_of("har_utils.models.b")
    monkeypatch.setattr(__import__(__name__), "graph", lambda: fake)
    import pytest

    with pytest.raises(AssertionError, match="upward imports"):
        test_every_stage_imports_only_the_stages_below_it()
    with pytest.raises(AssertionError, match="import cycles"):
        test_no_import_cycles()


def test_each_stage_is_a_package_with_a_docstring():
    for stage in STAGES:
        init = PACKAGE / stage / "__init__.py"
        assert init.is_file(), f"{stage}/ is not a package"
        assert ast.get_docstring(ast.parse(init.read_text())), f"{stage}/__init__.py says nothing of the stage"
