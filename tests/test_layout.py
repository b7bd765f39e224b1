"""The dependency rule of the layout, checked on the imports as written (those inside
functions too): each layer imports only the layers below it,

    base  <-  models  <-  gnc          (blimp_core/base, models, gnc: the algorithms)
    base  <-  hw                       (the hardware codecs and drivers)
    base  <-  bus                      (the bus, the recording, the in-process bus)
    analysis: every layer of the library but the bus
    nodes (apps/*.py, apps/sim)  <-  command (apps/cli)

the library never imports apps, and a node never imports another node or the command; of the library
only the bus (bus/session.py, node.py, ports.py, and local_bus.py, its in-process stand-in) speaks Zenoh and only the
recording speaks Rerun, so every algorithm runs and is tested without them; and the deployment's
processes are apps/'s."""

from __future__ import annotations

import ast
import functools
import re
from pathlib import Path

from blimp_core.base.sections import APPS

ROOT = Path(__file__).resolve().parents[1]


@functools.lru_cache(maxsize=None)
def parsed(path: Path) -> ast.Module:
    """A file's syntax tree, parsed once for every test of the module."""
    return ast.parse(path.read_text(), str(path))


@functools.lru_cache(maxsize=None)
def imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in a file, those inside functions too."""
    found = []
    for node in ast.walk(parsed(path)):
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
    assert offenders("blimp_core", lambda m: m.split(".")[0] == "zenoh", {"node.py", "ports.py", "session.py", "local_bus.py"}) == []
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
    "apps/radio": {"blimp_core", "apps.radio"},
    "apps/cli": {"blimp_core", "apps"},
}


PARTS = {"plant_sim": "apps.sim", "radio_bridge": "apps.radio"}  # a node's own package of parts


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
    # a node (apps/<node>.py) imports the library and its own parts' package (PARTS), never another node or
    # the command
    for path in sorted((ROOT / "apps").glob("*.py")):
        own = {"blimp_core"} | ({PARTS[path.stem]} if path.stem in PARTS else set())
        found += [f"{path.relative_to(ROOT)}:{line}: imports {module}" for line, module in imports(path)
                  if part_of(module) and not within(module, own)]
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


def test_every_node_says_whether_it_follows_the_clock():
    """FOLLOWS_CLOCK, a bool at the top of each node's module: app_main, the composer, the in-process
    graph and replay all read that one declaration."""
    for app in set(APPS) - {"router", "compose"}:
        tree = ast.parse((ROOT / "apps" / f"{app}.py").read_text())
        declared = [node.value.value for node in tree.body if isinstance(node, ast.Assign)
                    and [t.id for t in node.targets if isinstance(t, ast.Name)] == ["FOLLOWS_CLOCK"]
                    and isinstance(node.value, ast.Constant)]
        assert len(declared) == 1 and isinstance(declared[0], bool), app
    assert "getattr(module" not in (ROOT / "apps" / "compose.py").read_text()


def test_the_docs_index_every_equation_implemented():
    """docs/thesis.md's index of equations is `blimp graph --equations` as the code is."""
    from apps.cli.graph_cmd import equation_index

    index = equation_index()
    assert index.count("\n") > 40 and "| (3.23) |" in index and "`gnc.planar.point_q`" in index
    assert index in (ROOT / "docs" / "thesis.md").read_text()


def key_literals(path: Path) -> list[str]:
    """The Zenoh keys spelled out in a file's code: strings (f-strings too) that begin "blimp/", other
    than docstrings and documentation (a "<v>" placeholder)."""
    tree = parsed(path)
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
    """Every key the product uses comes from blimp_core/base/topics.py (the deployment files
    name processes and sections, not keys). The tests spell the wire's keys out on purpose: they are the
    outside peers (an operator's tool, an attacker, a fuzzer) that hold the key layout to its contract."""
    found = [hit for folder in ("blimp_core", "apps", "bench") for path in sorted((ROOT / folder).rglob("*.py"))
             if path != ROOT / "blimp_core" / "base" / "topics.py" for hit in key_literals(path)]
    assert found == []


def project_modules() -> dict[str, Path]:
    """Every module of blimp_core/ and apps/ by its dotted name (a package by its __init__)."""
    found = {}
    for top in ("blimp_core", "apps"):
        for path in (ROOT / top).rglob("*.py"):
            parts = path.relative_to(ROOT).with_suffix("").parts
            found[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return found


def imported_modules(path: Path, modules: dict[str, Path]) -> set[str]:
    """The project's modules a file imports, those inside functions too (`from a.b import c` is a.b.c when
    c is a module, else a.b)."""
    found = set()
    for node in ast.walk(parsed(path)):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name in modules}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module in modules:
            subs = {f"{node.module}.{alias.name}" for alias in node.names} & modules.keys()
            found |= subs if subs else {node.module}
    return found


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_module_imports_itself_round_a_circle():
    """No import circle anywhere in the project, through imports inside functions too (a function-local
    import hides a circle from Python, not from a reader)."""
    modules = project_modules()
    graph = {name: imported_modules(path, modules) - {name} for name, path in modules.items()}
    # a package's __init__ importing its own modules is not a circle of the code's meaning
    graph = {name: {m for m in deps if not (modules[name].name == "__init__.py" and m.startswith(name + "."))}
             for name, deps in graph.items()}
    assert circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]  # the check finds one
    assert circles(graph) == []


HISTORY = re.compile(r"\b[Ii]ssues? #?\d+|\(#\d+\)|\b[Ii]t used to\b|\bused to (?:be|keep|fly|take|say|give|cost|stop|run)\b"
                     r"|\(was \d|, now \d[\d.]* ?(?:s|cm|ms)\b")


def test_the_product_says_why_not_when():
    """Code, deployment files, docs and tests explain; they do not cite issues or tell what the code used to
    do (the history of figures is CHANGELOG.md's)."""
    files = [p for top in ("blimp_core", "apps", "firmware", "deploy", "scripts", "bench", "docs")
             for p in (ROOT / top).rglob("*") if p.is_file() and p.suffix in (".py", ".c", ".h", ".md", ".toml", ".sh",
                                                                                ".json5", "") and "results" not in p.parts]
    files += [ROOT / "README.md", *(p for p in (ROOT / "tests").glob("*.py") if p.name != "test_layout.py")]
    found = [f"{p.relative_to(ROOT)}:{n}: {line.strip()[:100]}" for p in files
             for n, line in enumerate(p.read_text(errors="replace").splitlines(), 1) if HISTORY.search(line)]
    assert HISTORY.search("as issue 12 says") and HISTORY.search("(was 8.5 cm)") and not HISTORY.search("is used to")
    assert found == []


def unused_imports(path: Path) -> list[str]:
    """The names a module imports at its top and never uses (an __init__'s re-exports aside)."""
    tree = parsed(path)
    imported = {}
    for node in tree.body:
        if isinstance(node, (ast.Import, ast.ImportFrom)) and getattr(node, "module", None) != "__future__":
            imported |= {(alias.asname or alias.name).split(".")[0]: node.lineno for alias in node.names}
    used = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
    text = path.read_text()
    return [f"{path.relative_to(ROOT)}:{line}: {name}" for name, line in imported.items()
            if name not in used and f'"{name}' not in text and f"'{name}" not in text]


def test_no_module_imports_what_it_does_not_use():
    files = [p for top in ("blimp_core", "apps", "bench", "tests") for p in (ROOT / top).rglob("*.py")
             if p.name != "__init__.py"]
    assert unused_imports(ROOT / "tests" / "test_layout.py") == []
    assert [f for p in files for f in unused_imports(p)] == []


def test_the_readme_and_docs_link_only_to_files_that_exist():
    """Every relative link of README.md, docs/ and firmware/'s pages names a file of the repository, and the
    README stays a newcomer's page (the depth is in docs/)."""
    pages = [ROOT / "README.md", *(ROOT / "docs").glob("*.md"), *(ROOT / "firmware").glob("*.md")]
    broken = [f"{page.relative_to(ROOT)}: {target}" for page in pages
              for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
              if not target.startswith(("http://", "https://")) and not (page.parent / target).exists()]
    assert broken == []
    assert len((ROOT / "README.md").read_text().splitlines()) <= 400
