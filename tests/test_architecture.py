"""The house shows its architecture (docs/architecture.md): no import cycle between files,
every import (at the top or inside a function) goes down the layers, no library module
imports the command layer, and imports inside functions only for the optional or heavy
packages the architecture doc lists."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "rpb_opt"

#: Layer of each module, by the longest matching prefix (docs/architecture.md).
LAYERS: dict[str, int] = {
    "rpb_opt.errors": 0,
    "rpb_opt.linalg": 0,
    "rpb_opt.io": 0,
    "rpb_opt.serialise": 0,
    "rpb_opt.plotting": 0,
    "rpb_opt.workers": 0,
    "rpb_opt.models.statespace": 0,
    "rpb_opt.analysis.freqresp": 0,
    "rpb_opt.analysis.variance": 0,
    "rpb_opt.analysis.excitation": 0,
    "rpb_opt.analysis.fidelity": 0,
    "rpb_opt.analysis.sync": 0,
    "rpb_opt.analysis.timesim": 0,
    "rpb_opt.analysis.crossing": 0,
    "rpb_opt.analysis.eigvals_small": 0,
    "rpb_opt.synthesis.uncertainty": 0,
    "rpb_opt.config": 1,  # the model configs (rig, bogie, ride) below the models they build
    "rpb_opt.models": 2,
    "rpb_opt.config.rpb": 3,  # configs that name model elements
    "rpb_opt.config.robust": 3,
    "rpb_opt.config.study": 3,
    "rpb_opt.controllers": 4,
    "rpb_opt.families": 5,
    "rpb_opt.analysis": 6,
    "rpb_opt.synthesis": 6,
    "rpb_opt.search": 7,
    "rpb_opt.export": 7,
    "rpb_opt.api": 8,
    "rpb_opt.reports": 8,
    "rpb_opt.service": 8,
    "rpb_opt.commands": 9,
    "rpb_opt": 10,  # the lazy namespace
}

#: Packages that may be imported inside functions (heavy or optional at import time).
LAZY_OK = {
    "control",
    "casadi",
    "matplotlib",
    "distributed",
    "dask",
    "rich",
    "uvicorn",
    "selenium",
    "psutil",
    "alembic",
    "sqlalchemy",
    "cvxpy",
    "clarabel",
    "scs",
    "pandas",
    "pyarrow",
    "scipy",
}


def _module(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _layer(mod: str) -> int:
    best = max((p for p in LAYERS if mod == p or mod.startswith(p + ".")), key=len)
    return LAYERS[best]


def _imports() -> dict[str, list[tuple[str, int, bool]]]:
    """module -> [(imported rpb_opt module or package, line, inside a function)]."""
    mods = {_module(p): p for p in PKG.rglob("*.py")}
    out: dict[str, list[tuple[str, int, bool]]] = {}
    for mod, path in mods.items():
        tree = ast.parse(path.read_text())
        found: list[tuple[str, int, bool]] = []

        def visit(node, in_func: bool, found=found, mod=mod) -> None:
            for ch in ast.iter_child_nodes(node):
                if isinstance(ch, ast.FunctionDef | ast.AsyncFunctionDef):
                    visit(ch, True)
                    continue
                if isinstance(ch, ast.If) and "TYPE_CHECKING" in ast.unparse(ch.test):
                    continue
                if isinstance(ch, ast.ImportFrom) and ch.level == 0 and ch.module:
                    names = [f"{ch.module}.{a.name}" for a in ch.names]
                    sub = [n for n in names if n in mods]
                    for target in sub or [ch.module]:
                        found.append((target, ch.lineno, in_func))
                elif isinstance(ch, ast.Import):
                    for a in ch.names:
                        found.append((a.name, ch.lineno, in_func))
                visit(ch, in_func)

        visit(tree, False)
        out[mod] = found
    return out


def test_imports_go_down_the_layers():
    bad = []
    for mod, imps in _imports().items():
        for target, line, _ in imps:
            if not target.startswith("rpb_opt") or target == "rpb_opt":
                continue
            if _layer(target) > _layer(mod):
                bad.append(f"{mod}:{line} imports {target}")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_no_import_cycle_between_files():
    imps = _imports()
    graph = {m: {t for t, _, _ in v if t in imps and t != m} for m, v in imps.items()}
    # a package's __init__ importing its own submodules is not a cycle of files
    for m in graph:
        graph[m] = {t for t in graph[m] if not t.startswith(m + ".")}
    seen: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def dfs(v: str) -> None:
        seen[v] = 1
        stack.append(v)
        for w in graph[v]:
            if seen.get(w) == 1:
                cycles.append(stack[stack.index(w) :] + [w])
            elif w not in seen:
                dfs(w)
        stack.pop()
        seen[v] = 2

    for v in sorted(graph):
        if v not in seen:
            dfs(v)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_imports_inside_functions_are_only_lazy_heavy_packages():
    bad = []
    for mod, imps in _imports().items():
        if _layer(mod) >= LAYERS["rpb_opt.commands"] or mod.startswith("rpb_opt.service"):
            continue  # entry points load the library on demand (fast --help, server start-up)
        for target, line, inside in imps:
            if inside and target.split(".")[0] not in LAZY_OK:
                bad.append(f"{mod}:{line} imports {target} inside a function")
    assert not bad, "\n".join(bad)


def test_library_never_imports_the_cli():
    bad = [
        f"{mod}:{line}"
        for mod, imps in _imports().items()
        if not mod.startswith(("rpb_opt.commands", "rpb_opt.service"))
        for target, line, _ in imps
        if target.startswith("rpb_opt.commands") or target == "cli"
    ]
    assert not bad, bad
