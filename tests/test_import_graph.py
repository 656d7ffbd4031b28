"""The modules of python/ilc import one another without a circle: every import counts,
at module level and inside functions (a function-level import only delays a circle),
relative (``from . import x``, ``from .x import y``) and absolute (``import ilc.x``,
``from ilc.x import y``). The package itself (``__init__.py``, which imports the
modules to re-export their names) is a node too: a module that takes a name from
``ilc`` rather than from the module defining it depends on every module."""

import ast
import sys
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "python" / "ilc"
INIT = "ilc"  # the node of __init__.py


def _modules() -> dict[str, Path]:
    return {("ilc" if p.name == "__init__.py" else f"ilc.{p.stem}"): p for p in sorted(PACKAGE.glob("*.py"))}


def _submodules() -> set[str]:
    # ilc._core is compiled (its stub, _core.pyi, names it): a leaf
    return set(_modules()) | {f"ilc.{p.stem}" for p in PACKAGE.glob("*.pyi")}


def _imports(name: str, path: Path) -> set[str]:
    """The ilc modules that the module ``name`` (in ``path``) imports, anywhere in it."""
    known = _submodules()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                module = f"{base}.{node.module}" if node.module else base
            else:
                module = node.module or ""
            # `from ilc import x`: the submodule x, or a name of the package itself
            targets = [f"{module}.{a.name}" if f"{module}.{a.name}" in known else module for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # ilc.x.y: the module ilc.x
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def _graph() -> dict[str, set[str]]:
    graph = {name: _imports(name, path) for name, path in _modules().items()}
    for leaf in _submodules() - set(graph):
        graph[leaf] = set()
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A circle of imports (its modules in order, the first repeated at the end), or None."""
    state: dict[str, str] = {}  # "open" while on the path, "done" after
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = "done"
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_package_imports_without_a_circle():
    graph = _graph()
    cycle = _cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_the_graph_sees_every_kind_of_import(tmp_path, monkeypatch):
    # The parser on a package of its own: each kind of import makes its edge, so the
    # test above cannot pass by missing them.
    pkg = tmp_path / "ilc"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("from .a import A\n")
    (pkg / "_core.pyi").write_text("")
    (pkg / "a.py").write_text("from . import _core\nA = 1\n")
    (pkg / "b.py").write_text("def f():\n    from .a import A\n")  # inside a function, relative
    (pkg / "c.py").write_text("import ilc.b\n")  # absolute
    (pkg / "d.py").write_text("from ilc import c\n")  # a submodule of the package
    (pkg / "e.py").write_text("from ilc import A\n")  # a name of the package: __init__
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", pkg)
    assert _graph() == {"ilc": {"ilc.a"}, "ilc._core": set(), "ilc.a": {"ilc._core"}, "ilc.b": {"ilc.a"},
                        "ilc.c": {"ilc.b"}, "ilc.d": {"ilc.c"}, "ilc.e": {"ilc"}}
    assert _cycle(_graph()) is None
    (pkg / "a.py").write_text("from . import _core\nA = 1\n\ndef g():\n    from .d import x\n")
    assert _cycle(_graph()) == ["ilc.a", "ilc.d", "ilc.c", "ilc.b", "ilc.a"]
