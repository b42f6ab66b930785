"""The house rules: packages import one way, the robot's daemon needs no simulator or plotting."""

from __future__ import annotations

import ast
import subprocess
import sys
import tomllib
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ("tiltd", "sim")        # sim/ installs as tiltd_sim


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "sim":
        parts[0] = "tiltd_sim"
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(imported module, at module level) for every import in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = {id(n) for n in tree.body}
    for node in tree.body:                      # imports under a module-level if/try count as top
        if isinstance(node, (ast.If, ast.Try)):
            top.update(id(n) for n in ast.walk(node))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, id(node) in top) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, id(node) in top))
            out += [(f"{node.module}.{a.name}", id(node) in top) for a in node.names]
    return out


def _package_of(module: str) -> str | None:
    """The node a module belongs to: ``tiltd.<sub>`` for subpackages and for the top-level
    modules (``tiltd.errors``, ``tiltd.app``...), ``tiltd_sim`` for the simulator; None for
    other code and for the bare ``tiltd`` package."""
    parts = module.split(".")
    if parts[0] == "tiltd_sim":
        return "tiltd_sim"
    if parts[0] != "tiltd" or len(parts) == 1:
        return None
    if (ROOT / "tiltd" / parts[1]).is_dir() or (ROOT / "tiltd" / f"{parts[1]}.py").is_file():
        return f"tiltd.{parts[1]}"
    return None


def _files() -> list[Path]:
    return sorted(p for d in SOURCES for p in (ROOT / d).rglob("*.py"))


def _package_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = defaultdict(set)
    for path in _files():
        src = _package_of(_module_name(path))
        for mod, _ in _imports(path):
            dst = _package_of(mod)
            if src and dst and dst != src:
                graph[src].add(dst)
    return graph


def test_no_import_cycle_between_packages() -> None:
    graph = _package_graph()
    cycles = []

    def visit(node: str, stack: list[str]) -> None:
        for nxt in sorted(graph.get(node, ())):
            if nxt in stack:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif len(stack) < 12:
                visit(nxt, stack + [nxt])

    for start in sorted(graph):
        visit(start, [start])
    assert not cycles, f"import cycles between packages: {cycles[:5]}"


def test_the_daemon_imports_the_simulator_only_in_the_cli_simulator_commands() -> None:
    offenders = []
    for path in _files():
        mod = _module_name(path)
        if not mod.startswith("tiltd.") and mod != "tiltd":
            continue
        for imported, at_top in _imports(path):
            if imported.split(".")[0] != "tiltd_sim":
                continue
            if not mod.startswith("tiltd.cli") or at_top:
                offenders.append(f"{path.relative_to(ROOT)} imports {imported}"
                                 f"{' at module level' if at_top else ''}")
    assert not offenders, offenders


def test_no_plugins_found_by_strings() -> None:
    for path in _files():
        text = path.read_text(encoding="utf-8")
        assert "import_module" not in text and "__import__" not in text, path


def test_core_dependencies_leave_out_the_simulator_and_plotting() -> None:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = " ".join(project["dependencies"]).lower()
    assert "mujoco" not in core and "matplotlib" not in core
    extras = project["optional-dependencies"]
    assert any("mujoco" in d for d in extras["sim"])
    assert any("matplotlib" in d for d in extras["plot"])
    assert {"sim", "plot", "docs", "test"} <= set(extras)


def test_the_daemon_runs_without_mujoco_and_matplotlib() -> None:
    # a None entry in sys.modules makes every import of that name fail, as in a venv
    # where the package is not installed
    code = (
        "import sys\n"
        "for name in ('mujoco', 'matplotlib', 'tiltd_sim'):\n"
        "    sys.modules[name] = None\n"
        "import tiltd.runtime, tiltd.runtime.daemon, tiltd.app, tiltd.runtime.deploy\n"
        "from tiltd.cli import main\n"
        "try:\n"
        "    main(['run', '--help'])\n"
        "except SystemExit as exc:\n"
        "    assert exc.code == 0, exc.code\n"
        "assert 'mujoco' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
        "print('ok')\n"
    )
    res = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert "usage: tiltd run" in res.stdout and res.stdout.rstrip().endswith("ok")


def test_simulator_commands_without_the_sim_extra_say_what_to_install() -> None:
    code = (
        "import sys\n"
        "sys.modules['mujoco'] = None\n"
        "from tiltd.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    for argv in (["demo", "--lockstep"], ["run", "--duration", "0.1"], ["sim", "pick"]):
        res = subprocess.run([sys.executable, "-c", code, *argv], check=False,
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
        out = res.stdout + res.stderr
        assert res.returncode == 1, (argv, out)
        assert "pip install 'tiltd[sim]'" in out and "Traceback" not in out, (argv, out)


def _module_graph() -> dict[str, set[str]]:
    """Module -> the modules of this tree it imports, at module level or inside a function
    (a package's ``__init__`` is not a node: importing a module through it is importing the
    module)."""
    modules = {_module_name(p) for p in _files() if p.name != "__init__.py"}
    graph: dict[str, set[str]] = defaultdict(set)
    for path in _files():
        src = _module_name(path)
        if path.name == "__init__.py":
            continue
        for mod, _ in _imports(path):
            if mod in modules and mod != src:
                graph[src].add(mod)
    return graph


def test_no_import_cycle_between_modules() -> None:
    """No two modules import each other, directly or round a loop, even from inside a
    function: a cycle hidden in a function-level import is still a cycle of the design."""
    graph = _module_graph()
    state: dict[str, int] = {}          # 1: on the current path, 2: done
    cycles: list[list[str]] = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = 2

    for start in sorted(graph):
        if start not in state:
            visit(start, [start])
    assert not cycles, f"import cycles between modules: {cycles[:5]}"
