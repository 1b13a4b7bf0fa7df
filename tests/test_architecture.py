"""The shape of the library: imports point one way, modules stay small."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "glados"
MAX_LINES = 400
# the modules at the package's root: its public surface and what drives the subsystems; the rest
# lives in a subsystem's folder (sessions, settings, fitting, stages, priors, ...)
ROOT_MODULES = {"__init__", "camera", "cli", "cli_inputs", "events", "export", "pipeline", "splats", "state", "tour"}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in PACKAGE.rglob("*.py")}


def _type_checking_only(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The glados modules ``name`` imports anywhere (functions too), except under TYPE_CHECKING."""
    is_package = path.name == "__init__.py"
    base = name.split(".") if is_package else name.split(".")[:-1]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if _type_checking_only(child):
                continue
            if isinstance(child, ast.Import):
                found.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    target = ".".join(base[: len(base) - child.level + 1] + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                for alias in child.names:
                    sub = f"{target}.{alias.name}"
                    found.add(sub if sub in known else target)
            visit(child)

    visit(ast.parse(path.read_text()))
    return {m for m in found if m in known and m != name}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph``, or None (depth-first search with colours)."""
    colour = dict.fromkeys(graph, 0)
    stack: list[str] = []

    def dfs(node: str) -> list[str] | None:
        colour[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if colour[nxt] == 1:
                return stack[stack.index(nxt):] + [nxt]
            if colour[nxt] == 0 and (found := dfs(nxt)):
                return found
        stack.pop()
        colour[node] = 2
        return None

    for node in sorted(graph):
        if colour[node] == 0 and (found := dfs(node)):
            return found
    return None


def test_the_import_graph_of_the_library_has_no_cycle():
    modules = _modules()
    graph = {name: _imports(name, path, set(modules)) for name, path in modules.items()}
    assert "glados.stages.contract" in graph["glados.pipeline"] | graph["glados.stages"]
    assert _cycle(graph) is None, " -> ".join(_cycle(graph))


def test_the_cycle_finder_finds_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_importing_the_stages_does_not_import_the_pipeline():
    code = "import sys, glados.stages; print(sorted(m for m in sys.modules if m.startswith('glados.')))"
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT).stdout
    assert "glados.stages" in loaded and "glados.pipeline" not in loaded
    assert "glados.stages.coarse" not in loaded  # the stage modules load only when asked for


def test_the_session_commands_and_bad_input_start_without_torch(tmp_path):
    # listing sessions, or being told an input is bad, should not wait seconds for torch
    code = ("import sys, glados.cli as c; codes = [c.main(['--sessions', sys.argv[1], 'session', 'list']), "
            "c.main(['run', 'missing.jpg', 'missing.jpg'])]; "
            "print(codes, [m for m in ('torch', 'scipy.spatial', 'glados.pipeline') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, check=True,
                         cwd=ROOT).stdout
    assert out.strip().splitlines()[-1] == "[0, 3] []"


def test_the_library_never_imports_the_front_ends():
    modules = _modules()
    for name, path in modules.items():
        tree = ast.parse(path.read_text())
        names = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        names |= {(n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and not n.level}
        assert not names & {"gradio", "viser", "app"}, name


def test_no_module_is_over_the_size_limit():
    long = {str(p.relative_to(ROOT)): n for p in [*PACKAGE.rglob("*.py"), *(ROOT / "app").rglob("*.py")]
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_the_package_root_holds_only_its_surface_and_every_module_sits_in_a_subsystem():
    loose = {p.stem for p in PACKAGE.glob("*.py")} - ROOT_MODULES
    assert not loose, f"modules loose at glados/'s root (put them in a subsystem's folder): {sorted(loose)}"
    for folder in (p for p in PACKAGE.iterdir() if p.is_dir() and p.name != "__pycache__" and any(p.glob("*.py"))):
        doc = ast.get_docstring(ast.parse((folder / "__init__.py").read_text())) if (folder / "__init__.py").exists() else None
        assert doc, f"glados/{folder.name}/ says in its __init__ docstring what it holds"
