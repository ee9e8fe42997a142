"""The package layering holds: no module imports another package's private module, no package's
modules import each other in a cycle (function-level imports included), and the core packages
neither parse arguments nor exit."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2] / "src"
CORE = ("imaging", "mesh", "dynamics", "control", "registration", "clinical")


def _modules() -> dict[str, Path]:
    out = {}
    for path in (ROOT / "heartsteer").rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The heartsteer modules ``path`` imports anywhere in it (``from X import Y`` counts X, and
    X.Y when Y is a module)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("heartsteer"):
            found.add(node.module)
            found.update(f"{node.module}.{a.name}" for a in node.names if f"{node.module}.{a.name}" in modules)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("heartsteer"))
    return found


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_no_module_imports_another_packages_private_module():
    modules = _modules()
    bad = []
    for name, path in modules.items():
        for target in _imports(path, modules):
            private = [p for p in target.split(".")[2:] if p.startswith("_")]
            if private and _package(target) != _package(name):
                bad.append(f"{name} imports {target}")
    assert bad == []


def test_no_package_has_an_import_cycle():
    modules = _modules()
    graph = {name: {t for t in _imports(path, modules) if t in modules and t != name}
             for name, path in modules.items()}
    cycles = []
    for package in {_package(m) for m in modules if _package(m)}:
        members = {m for m in modules if _package(m) == package and m != f"heartsteer.{package}"}
        state: dict[str, int] = {}

        def visit(m, stack, members=members, state=state):
            state[m] = 1
            stack.append(m)
            for d in sorted(graph[m] & members):
                if state.get(d) == 1:
                    cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
                elif d not in state:
                    visit(d, stack)
            stack.pop()
            state[m] = 2

        for m in sorted(members):
            if m not in state:
                visit(m, [])
    assert cycles == []


def test_core_packages_neither_parse_arguments_nor_exit():
    bad = []
    for name, path in _modules().items():
        if _package(name) not in CORE:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) else [])
                if "argparse" in names or any(n and (n == "heartsteer.cli" or n.startswith("heartsteer.cli."))
                                              for n in names):
                    bad.append(f"{name}: imports {names}")
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "exit" \
                    and isinstance(node.func.value, ast.Name) and node.func.value.id == "sys":
                bad.append(f"{name}: sys.exit")
    assert bad == []


def test_the_checks_see_what_they_look_for():
    """The walk finds imports inside functions, and a private module by its path."""
    modules = _modules()
    assert "heartsteer.control._blocks" in _imports(modules["heartsteer.control.locally_optimal"], modules)
    assert any(p.startswith("_") for p in "heartsteer.control._blocks".split(".")[2:])
    assert len([m for m in modules if _package(m) == "control"]) >= 15


def test_no_two_public_functions_or_classes_share_a_name():
    """A public name means one thing (issue #22: two ``image_targets`` and two ``write_targets`` meant different
    things). The io format modules' ``read`` and ``write`` are the exception: they are called qualified
    (``io.nifti.read``), as meshio's are."""
    import importlib
    import inspect
    import pkgutil
    from collections import defaultdict

    import heartsteer

    owners = defaultdict(set)
    for info in pkgutil.walk_packages(heartsteer.__path__, "heartsteer."):
        if ".cli" in info.name:
            continue
        module = importlib.import_module(info.name)
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name, None)
            if inspect.isfunction(obj) or inspect.isclass(obj):
                owners[name].add(f"{obj.__module__}.{obj.__qualname__}")
    def qualified_io(name, where):
        return name in ("read", "write") and all(w.startswith("heartsteer.io.") for w in where)

    shared = {name: sorted(where) for name, where in owners.items() if len(where) > 1 and not qualified_io(name, where)}
    assert not shared, shared
