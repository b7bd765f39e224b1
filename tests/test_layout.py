"""The dependency rule of the layout (issue 20), checked on the imports as written: the library
(blimp_core) never imports the processes and commands built on it (apps); of the library only the bus
(bus.py, and local_bus.py, its in-process stand-in) speaks Zenoh and only the recording speaks Rerun,
so every algorithm runs and is tested without them; and the deployment's processes are apps/'s."""

from __future__ import annotations

import ast
from pathlib import Path

from blimp_core.config import APPS

ROOT = Path(__file__).resolve().parents[1]


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in a file, those inside functions too."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def offenders(folder: str, banned, allowed: set[str] = frozenset()) -> list[str]:
    return [f"{path.relative_to(ROOT)}:{line}: imports {module}"
            for path in sorted((ROOT / folder).rglob("*.py")) if path.name not in allowed
            for line, module in imports(path) if banned(module)]


def test_the_library_never_imports_the_apps():
    assert offenders("blimp_core", lambda m: m == "apps" or m.startswith("apps.")) == []
    # nor reaches them by name (importlib, find_spec, "python -m apps.x" built in the library)
    named = [f"{p.relative_to(ROOT)}" for p in (ROOT / "blimp_core").rglob("*.py")
             if "importlib" in {m.split(".")[0] for _, m in imports(p)}]
    assert named == []


def test_only_the_bus_speaks_zenoh_and_only_the_recording_rerun():
    assert offenders("blimp_core", lambda m: m.split(".")[0] == "zenoh", {"bus.py", "local_bus.py"}) == []
    assert offenders("blimp_core", lambda m: m.split(".")[0] == "rerun", {"recording.py"}) == []


def test_the_deployments_processes_are_the_modules_of_apps():
    runnable = {p.stem for p in (ROOT / "apps").glob("*.py")
                if "app_main(" in p.read_text() and p.stem not in ("__init__",)} | {"router", "compose"}
    assert set(APPS) == runnable, (sorted(set(APPS) - runnable), sorted(runnable - set(APPS)))
    for app in APPS:
        assert 'if __name__ == "__main__":' in (ROOT / "apps" / f"{app}.py").read_text(), app


def test_the_readme_indexes_every_equation_implemented():
    """The README's index of equations is `blimp graph --equations` as the code is now (issue 20)."""
    from apps.graph_cmd import equation_index

    index = equation_index()
    assert index.count("\n") > 40 and "| (3.23) |" in index and "`planar.point_q`" in index
    assert index in (ROOT / "README.md").read_text()
