"""The package's layering: command line → runners → learners, envs, shaping → the paper core.

Read from the source (``ast``), counting imports inside functions too:

* no import cycle among the package's modules;
* no module imports the command-line modules (``introspective_dqn.cli``, ``.train``, and the
  public faces ``.analyze`` and ``.showcase``);
* the paper core (``introspective_dqn.core``: queue, returns, similarity, potential, shaping,
  rng, demos) imports nothing outside it;
* the analysis side (``introspective_dqn.analysis``) imports nothing outside it, so it reads
  rows without the training code;
* no function is longer than 150 lines (each loop reads top to bottom on about a screen or two);
* every package name a script, benchmark or example imports exists.
"""

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "introspective_dqn"
CORE = {"queue", "returns", "similarity", "potential", "shaping", "rng", "demos"}
CLI = {"introspective_dqn.cli", "introspective_dqn.train", "introspective_dqn.analyze", "introspective_dqn.showcase"}


def module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def modules() -> dict[str, ast.Module]:
    return {module_name(p): ast.parse(p.read_text(), str(p)) for p in sorted(PKG.rglob("*.py"))}


def imports(name: str, tree: ast.Module, known: set[str]) -> set[str]:
    """Package modules ``name`` imports anywhere in its source (relative imports resolved)."""
    pkg = name if (PKG.parent / name.replace(".", "/") / "__init__.py").exists() else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            targets = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name and t != "introspective_dqn":
                out.add(t)
    return out


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    return {name: imports(name, tree, known) for name, tree in mods.items()}


def test_no_import_cycle():
    g = graph()
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n):
        state[n] = 1
        stack.append(n)
        for m in sorted(g[n]):
            if state.get(m) == 1:
                cycle = stack[stack.index(m):] + [m]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if m not in state:
                visit(m)
        stack.pop()
        state[n] = 2

    for n in sorted(g):
        if n not in state:
            visit(n)


def test_nothing_imports_the_command_line():
    for name, deps in graph().items():
        if name not in CLI:
            assert not deps & CLI, f"{name} imports {deps & CLI}"


def test_the_paper_core_imports_only_the_core():
    g = graph()
    core = {n for n in g if n.startswith("introspective_dqn.core.")}
    assert {n.split(".")[2] for n in core} == CORE  # the folder holds the paper's concepts, no more
    for name in core:
        outside = {d for d in g[name] if not d.startswith("introspective_dqn.core")}
        assert not outside, f"{name} (paper core) imports {outside}"


def test_the_analysis_side_imports_only_itself():
    for name, deps in graph().items():
        if name.startswith("introspective_dqn.analysis"):
            outside = {d for d in deps if not d.startswith("introspective_dqn.analysis")}
            assert not outside, f"{name} (analysis) imports {outside}"


def test_no_function_longer_than_150_lines():
    long = []
    for name, tree in modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > 150:
                    long.append(f"{name}.{node.name}: {n} lines")
    assert not long, long


def test_the_scripts_and_benchmarks_import_what_exists():
    """Every ``introspective_dqn`` name that a script, benchmark or example imports exists (their
    imports run only when a user runs them, so a moved module would otherwise go unnoticed)."""
    import importlib

    root = PKG.parent
    missing = []
    for path in sorted([*root.glob("scripts/*.py"), *root.glob("benchmarks/*.py"), *root.rglob("examples/*.py")]):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("introspective_dqn"):
                module = importlib.import_module(node.module)
                for alias in node.names:
                    if not hasattr(module, alias.name):
                        try:
                            importlib.import_module(f"{node.module}.{alias.name}")
                        except ModuleNotFoundError:
                            missing.append(f"{path.relative_to(root)}: {node.module}.{alias.name}")
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    if alias.name.startswith("introspective_dqn"):
                        importlib.import_module(alias.name)
    assert not missing, missing
