"""The dependency rule of the layout (issue 20), checked on the imports as written (those inside
functions too): each layer imports only the layers below it,

    base  <-  models  <-  gnc          (blimp_core/base, models, gnc: the algorithms)
    base  <-  hw                       (the hardware codecs and drivers)
    base  <-  bus                      (the bus, the recording, the in-process bus)
    analysis: every layer of the library but the bus
    nodes (apps/*.py, apps/sim)  <-  command (apps/cli)

the library never imports apps, and a node never imports another node or the command; of the library
only the bus (bus/node.py, and bus/local_bus.py, its in-process stand-in) speaks Zenoh and only the
recording speaks Rerun, so every algorithm runs and is tested without them; and the deployment's
processes are apps/'s."""

from __future__ import annotations

import ast
from pathlib import Path

from blimp_core.base.config import APPS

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
    assert offenders("blimp_core", lambda m: m.split(".")[0] == "zenoh", {"node.py", "local_bus.py"}) == []
    assert offenders("blimp_core", lambda m: m.split(".")[0] == "rerun", {"recording.py"}) == []


LAYERS = {  # what each part of the project may import of the project
    "blimp_core/base": {"blimp_core.base"},
    "blimp_core/models": {"blimp_core.base", "blimp_core.models"},
    "blimp_core/gnc": {"blimp_core.base", "blimp_core.models", "blimp_core.gnc"},
    "blimp_core/hw": {"blimp_core.base", "blimp_core.hw"},
    "blimp_core/bus": {"blimp_core.base", "blimp_core.bus"},
    "blimp_core/analysis": {"blimp_core.base", "blimp_core.models", "blimp_core.gnc", "blimp_core.hw",
                            "blimp_core.analysis"},
    "apps/sim": {"blimp_core", "apps.sim"},
    "apps/cli": {"blimp_core", "apps"},
}


def part_of(module: str) -> str | None:
    """The layer a module of the project belongs to (blimp_core.gnc.planar -> blimp_core.gnc), None if not ours."""
    parts = module.split(".")
    if parts[0] not in ("blimp_core", "apps"):
        return None
    return ".".join(parts[:2]) if len(parts) > 1 else parts[0]


def within(module: str, allowed: set[str]) -> bool:
    return any(module == a or module.startswith(a + ".") for a in allowed)


def test_each_layer_imports_only_the_layers_below_it():
    found = []
    for folder, allowed in LAYERS.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            found += [f"{path.relative_to(ROOT)}:{line}: imports {module}" for line, module in imports(path)
                      if part_of(module) and not within(module, allowed)]
    # a node (apps/<node>.py) imports the library and the simulator's parts, never another node or the command
    for path in sorted((ROOT / "apps").glob("*.py")):
        found += [f"{path.relative_to(ROOT)}:{line}: imports {module}" for line, module in imports(path)
                  if part_of(module) and not within(module, {"blimp_core", "apps.sim"})
                  and not (path.stem == "plant_sim" and module == "apps.sim")]
    assert found == []
    layers = {folder.split("/")[1] for folder in LAYERS if folder.startswith("blimp_core")}
    assert {p.name for p in (ROOT / "blimp_core").iterdir() if p.is_dir() and p.name != "__pycache__"} == layers
    assert sorted(p.name for p in (ROOT / "blimp_core").glob("*.py")) == ["__init__.py"]  # every module in its layer


def test_the_deployments_processes_are_the_modules_of_apps():
    runnable = {p.stem for p in (ROOT / "apps").glob("*.py")
                if "app_main(" in p.read_text() and p.stem not in ("__init__",)} | {"router", "compose"}
    assert set(APPS) == runnable, (sorted(set(APPS) - runnable), sorted(runnable - set(APPS)))
    for app in APPS:
        assert 'if __name__ == "__main__":' in (ROOT / "apps" / f"{app}.py").read_text(), app


def test_the_readme_indexes_every_equation_implemented():
    """The README's index of equations is `blimp graph --equations` as the code is now (issue 20)."""
    from apps.cli.graph_cmd import equation_index

    index = equation_index()
    assert index.count("\n") > 40 and "| (3.23) |" in index and "`gnc.planar.point_q`" in index
    assert index in (ROOT / "README.md").read_text()


def key_literals(path: Path) -> list[str]:
    """The Zenoh keys spelled out in a file's code: strings (f-strings too) that begin "blimp/", other
    than docstrings and documentation (a "<v>" placeholder)."""
    tree = ast.parse(path.read_text(), str(path))
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    docstrings |= {id(v) for n in ast.walk(tree) if isinstance(n, ast.JoinedStr) for v in n.values}  # seen whole
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
            text = str(node.values[0].value)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            text = node.value
        else:
            continue
        if text.startswith("blimp/") and "<" not in text:
            found.append(f"{path.relative_to(ROOT)}:{node.lineno}: {text!r}")
    return found


def test_no_key_is_spelled_out_but_in_the_topic_table():
    """Issue 20: every key the product uses comes from blimp_core/base/topics.py (the deployment files
    name processes and sections, not keys). The tests spell the wire's keys out on purpose: they are the
    outside peers (an operator's tool, an attacker, a fuzzer) that hold the key layout to its contract."""
    found = [hit for folder in ("blimp_core", "apps", "bench") for path in sorted((ROOT / folder).rglob("*.py"))
             if path != ROOT / "blimp_core" / "base" / "topics.py" for hit in key_literals(path)]
    assert found == []
