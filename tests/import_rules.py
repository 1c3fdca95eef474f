"""The package's import rules, read from the source with ``ast`` (nothing is imported).

Why a test and not a convention: "imports point down only" (docs/DESIGN.md) erodes one lazy
``import`` at a time, and Python only complains about a cycle when the import order happens to
hit it. So every ``.py`` file is parsed, every import statement in it collected — module level
and inside functions alike (a lazy import is still an import), relative ones resolved,
``from pkg import mod`` read as importing the module ``pkg.mod`` — and four rules are checked:

* ``shell``: a package imports a package it must never know (the core the shell, a step a flow);
  ``library``: the same for the shell's libraries (no MLflow, Prefect or typer in the core);
* ``layer``: a core package imports a core package outside its row of the layer table;
* ``private``: ``from a.x import _name`` across top packages (the name is private to ``a``);
* ``cycle``: modules that import each other, directly or round a loop (``if TYPE_CHECKING:``
  imports excluded: they never run).

Plus ``unplaced``: a top package that no table mentions, so that a new package has to be placed
in the layering before it can be imported. The tables themselves live in the test
(tests/test_import_rules.py); this module only knows how to read imports and apply tables.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Import:
    """One imported module (or one name from a module), where it is written.

    ``name`` is the name as written after ``from … import`` (``None`` for ``import x``), kept to
    judge privacy whether it names a module or an attribute. An ``attribute`` record is no import
    but a use, ``m._name`` on a module ``m`` imported under that name: the privacy rule reads it,
    the graph rules do not.
    """

    importer: str
    target: str
    name: str | None
    path: Path
    line: int
    type_only: bool
    attribute: bool = False


@dataclass(frozen=True)
class Offence:
    """A broken rule at one line: printed as ``path:line: [rule] message``."""

    path: Path
    line: int
    rule: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: [{self.rule}] {self.message}"


def module_files(roots: Iterable[Path]) -> dict[str, Path]:
    """Every module under the package folders ``roots``, by dotted name (``pkg/__init__.py`` is ``pkg``).

    A root's own folder name is its package name (``src/tirelake`` → ``tirelake``).
    """
    modules: dict[str, Path] = {}
    for root in roots:
        for path in sorted(root.rglob("*.py")):
            parts = [root.name, *path.relative_to(root).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            modules[".".join(parts)] = path
    return modules


def top_package(module: str) -> str:
    """The package a module belongs to for the rules: ``tirelake.lake.store`` → ``lake``.

    The top-level modules are their own packages (``tirelake.tracking`` → ``tracking``); the root
    package itself is ``tirelake``, and another root (``benchmarks.common``) is its root's name.
    """
    parts = module.split(".")
    if parts[0] == "tirelake" and len(parts) > 1:
        return parts[1]
    return parts[0]


def imports(modules: Mapping[str, Path]) -> list[Import]:
    """Every import statement of every module, lazy ones included, resolved to module names."""
    found: list[Import] = []
    for module, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        found.extend(_Collector(module, package, path, modules).collect(tree))
    return found


class _Collector(ast.NodeVisitor):
    """Walks one module's tree, knowing whether it is inside an ``if TYPE_CHECKING:`` block."""

    def __init__(self, module: str, package: str, path: Path, modules: Mapping[str, Path]) -> None:
        self.module, self.package, self.path, self.modules = module, package, path, modules
        self.type_only = False
        self.found: list[Import] = []
        self.bound: dict[str, str] = {}  # local name → our module imported under it (whole file)

    def collect(self, tree: ast.AST) -> list[Import]:
        self.visit(tree)
        return self.found

    def visit_If(self, node: ast.If) -> None:
        if not _is_type_checking(node.test):
            self.generic_visit(node)
            return
        outer, self.type_only = self.type_only, True
        for child in node.body:
            self.visit(child)
        self.type_only = outer
        for child in node.orelse:
            self.visit(child)

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            target = self._known(alias.name)
            self._add(target, None, node)
            if alias.asname and target == alias.name:
                self.bound[alias.asname] = target

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        source = self._absolute(node.module, node.level)
        for alias in node.names:
            submodule = f"{source}.{alias.name}"
            target = submodule if submodule in self.modules else self._known(source)
            self._add(target, alias.name, node)
            if target == submodule:
                self.bound[alias.asname or alias.name] = target

    def visit_Attribute(self, node: ast.Attribute) -> None:
        """``m._name`` where ``m`` was bound by an import of one of our modules above it."""
        value = node.value
        if isinstance(value, ast.Name) and value.id in self.bound:
            self.found.append(
                Import(self.module, self.bound[value.id], node.attr, self.path, node.lineno, False, True)
            )
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        """``importlib.import_module("tirelake.x")`` with a literal name is an import too."""
        func = node.func
        called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
        if called == "import_module" and node.args:
            first = node.args[0]
            if isinstance(first, ast.Constant) and isinstance(first.value, str) and first.value[:1] != ".":
                self._add(self._known(first.value), None, node)
        self.generic_visit(node)

    def _absolute(self, module: str | None, level: int) -> str:
        """The absolute name of ``from <level dots><module> import …`` written in this module."""
        if level == 0:
            return module or ""
        base = self.package.split(".")
        base = base[: len(base) - (level - 1)]
        return ".".join([*base, module] if module else base)

    def _known(self, name: str) -> str:
        """The longest prefix of ``name`` that is one of our modules (``name`` itself if none is)."""
        parts = name.split(".")
        for end in range(len(parts), 0, -1):
            candidate = ".".join(parts[:end])
            if candidate in self.modules:
                return candidate
        return name

    def _add(self, target: str, name: str | None, node: ast.stmt | ast.expr) -> None:
        self.found.append(Import(self.module, target, name, self.path, node.lineno, self.type_only))


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _ours(found: Iterable[Import], modules: Mapping[str, Path], uses: bool = False) -> Iterator[Import]:
    """The imports of one of our modules by another (third-party and self-imports left out).

    With ``uses``, the ``m._name`` attribute uses too.
    """
    return (i for i in found if i.target in modules and i.target != i.importer and (uses or not i.attribute))


def shell_offences(
    found: Iterable[Import], modules: Mapping[str, Path], forbidden: Mapping[str, Iterable[str]]
) -> list[Offence]:
    """Imports of a package that ``forbidden[importer's package]`` says it must never know."""
    offences = []
    for imp in _ours(found, modules):
        source, target = top_package(imp.importer), top_package(imp.target)
        if target in set(forbidden.get(source, ())):
            offences.append(
                Offence(
                    imp.path,
                    imp.line,
                    "shell",
                    f"{imp.importer} imports {imp.target}: {source} must not know {target}",
                )
            )
    return _unique(offences)


def library_offences(
    found: Iterable[Import], modules: Mapping[str, Path], forbidden: Mapping[str, Iterable[str]]
) -> list[Offence]:
    """Imports of a third-party library (by its top name) that ``forbidden[importer's package]`` bans."""
    offences = []
    for imp in found:
        if imp.attribute or imp.target in modules:
            continue
        source, library = top_package(imp.importer), imp.target.split(".")[0]
        if library in set(forbidden.get(source, ())):
            offences.append(
                Offence(
                    imp.path, imp.line, "library", f"{imp.importer} imports {imp.target}: not in {source}"
                )
            )
    return _unique(offences)


def layer_offences(
    found: Iterable[Import],
    modules: Mapping[str, Path],
    layers: Mapping[str, Iterable[str]],
    base: Iterable[str],
) -> list[Offence]:
    """Core-to-core imports outside the layer table (every core package may import ``base``)."""
    base = set(base)
    offences = []
    for imp in _ours(found, modules):
        source, target = top_package(imp.importer), top_package(imp.target)
        if source not in layers or target not in layers or target == source or target in base:
            continue
        if target not in set(layers[source]):
            offences.append(
                Offence(
                    imp.path,
                    imp.line,
                    "layer",
                    f"{imp.importer} imports {imp.target}: {source} may import {_row(layers[source])}",
                )
            )
    return _unique(offences)


def _row(allowed: Iterable[str]) -> str:
    allowed = sorted(allowed)
    return f"only {', '.join(allowed)}" if allowed else "no other core package"


def private_offences(found: Iterable[Import], modules: Mapping[str, Path]) -> list[Offence]:
    """``from a.x import _name`` (a private module too, or ``x._name``) written outside top package ``a``."""
    offences = []
    for imp in _ours(found, modules, uses=True):
        if imp.name is None or not _is_private(imp.name):
            continue
        if top_package(imp.importer) != top_package(imp.target):
            offences.append(
                Offence(
                    imp.path,
                    imp.line,
                    "private",
                    f"{imp.importer} {'uses' if imp.attribute else 'imports'} {imp.name} from {imp.target}: "
                    f"private to {top_package(imp.target)}",
                )
            )
    return _unique(offences)


def _unique(offences: list[Offence]) -> list[Offence]:
    """One offence per line and message: ``from a import b, c`` is one import of ``a``."""
    return list(dict.fromkeys(offences))


def _is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def unplaced_offences(
    found: Iterable[Import], modules: Mapping[str, Path], placed: Iterable[str], package: str
) -> list[Offence]:
    """Top packages of ``package`` that no table places (one offence per package, at its first file)."""
    placed = set(placed)
    first: dict[str, Path] = {}
    for module, path in sorted(modules.items()):
        if module.split(".")[0] == package and top_package(module) not in placed:
            first.setdefault(top_package(module), path)
    return [
        Offence(path, 1, "unplaced", f"{package}.{name} is in no layer table: place it (core, base or shell)")
        for name, path in sorted(first.items())
    ]


def cycle_offences(found: Iterable[Import], modules: Mapping[str, Path]) -> list[Offence]:
    """Every import inside a strongly connected component of the module graph (runtime imports only)."""
    edges: dict[str, list[Import]] = {}
    for imp in _ours(found, modules):
        if not imp.type_only:
            edges.setdefault(imp.importer, []).append(imp)
    offences = []
    for component in strongly_connected(modules, {m: [i.target for i in e] for m, e in edges.items()}):
        if len(component) < 2:
            continue
        members = ", ".join(sorted(component))
        for module in sorted(component):
            for imp in edges.get(module, []):
                if imp.target in component:
                    offences.append(
                        Offence(
                            imp.path,
                            imp.line,
                            "cycle",
                            f"{imp.importer} imports {imp.target} (cycle: {members})",
                        )
                    )
    return _unique(offences)


def strongly_connected(nodes: Iterable[str], successors: Mapping[str, Iterable[str]]) -> list[set[str]]:
    """Tarjan's strongly connected components, iteratively (no recursion limit to meet)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(successors.get(start, ())))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(successors.get(child, ()))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                components.append(component)
    return components
