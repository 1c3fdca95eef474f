"""The import rules of ``tirelake``: a pure core in layers, a shell around it, no cycles.

docs/DESIGN.md: "a pure core (rig, lake, features, models, online) with no Prefect, MLflow or paths
inside; steps that do each stage's I/O; and a thin shell (flows, cli) that only wires and
orchestrates. Imports point down only." The tables below are that sentence made checkable; the
checker (tests/import_rules.py) reads every file of ``src/tirelake`` and ``benchmarks`` with
``ast``, lazy imports included, and each test lists every offence as ``file:line: [rule] …``.

The first half checks the real tree; the second checks the checker on tiny synthetic packages,
so that a rule that silently stopped matching would fail here too.
"""

from __future__ import annotations

import importlib.util
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = (REPO / "src" / "tirelake", REPO / "benchmarks")


def _load_checker():
    """tests/ is not a package: load the checker by path, as the other test folders load helpers."""
    name = "tirelake_tests_import_rules"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).parent / "import_rules.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


rules = _load_checker()

# The base modules: every package may import them, and they import no core package themselves.
BASE = frozenset({"errors", "config", "tirelake"})

# The core's layers: package → the other core packages it may import (every one may import BASE).
# Read bottom-up: the rig's world (formats, test plan, simulator) and the lake's layout know
# nothing else; ingest puts rig files into the lake; features read the lake and the rig's test
# plan; the estimators are generic arrays-in, arrays-out and know no core package at all; the
# streaming estimator runs features and models on a stream; the report tabulates models'
# results over lake data and features.
CORE_LAYERS: dict[str, frozenset[str]] = {
    "errors": frozenset(),
    "config": frozenset(),
    "tirelake": frozenset(),
    "rig": frozenset(),
    "lake": frozenset(),
    "models": frozenset(),
    "ingest": frozenset({"rig", "lake"}),
    "features": frozenset({"rig", "lake"}),
    "online": frozenset({"rig", "lake", "features", "models"}),
    "report": frozenset({"lake", "features", "models"}),
}

# The shell: Prefect (with the local servers, flows/services.py), typer, MLflow (``model_store``:
# online's models in it) and each stage's I/O (``steps``).
SHELL = frozenset({"flows", "cli", "steps", "tracking", "model_store"})

# Package → packages it must never import. The core knows no shell; below the CLI nothing knows the
# CLI, below the flows nothing knows Prefect's wiring; and nothing in the installed package knows
# ``benchmarks``, which is not installed with it. ``tracking`` runs in every training stage: it must
# not pull ``online`` (or ``model_store``, which does) into their DVC deps (tests/flows/test_dvc_deps.py).
NEVER: dict[str, frozenset[str]] = {
    **{core: SHELL | {"benchmarks"} for core in CORE_LAYERS},
    "steps": frozenset({"flows", "cli", "benchmarks"}),
    "tracking": frozenset({"flows", "cli", "benchmarks", "online", "model_store"}),
    "model_store": frozenset({"flows", "cli", "benchmarks"}),
    "flows": frozenset({"cli", "benchmarks"}),
    "cli": frozenset({"benchmarks"}),
}

# The libraries that are the shell's business (tracking, orchestration, the command line, the
# pipeline): "no Prefect, MLflow or paths inside" the core, by name. numpy, polars, torch … are fine.
SHELL_LIBRARIES = frozenset(
    {"mlflow", "prefect", "prefect_dask", "dask", "distributed", "typer", "rich", "dvc"}
)
NEVER_LIBRARIES: dict[str, frozenset[str]] = dict.fromkeys(CORE_LAYERS, SHELL_LIBRARIES)


@pytest.fixture(scope="module")
def tree():
    """The modules of the real tree and every import in them, read once."""
    modules = rules.module_files(ROOTS)
    return modules, rules.imports(modules)


def _report(offences) -> str:
    return "\n" + "\n".join(str(o) for o in sorted(offences, key=lambda o: (str(o.path), o.line)))


def test_every_package_has_a_layer(tree):
    modules, found = tree
    offences = rules.unplaced_offences(found, modules, CORE_LAYERS.keys() | SHELL, "tirelake")
    assert not offences, _report(offences)


def test_the_core_never_imports_the_shell(tree):
    modules, found = tree
    offences = rules.shell_offences(found, modules, NEVER)
    assert not offences, _report(offences)


def test_the_core_imports_none_of_the_shells_libraries(tree):
    modules, found = tree
    offences = rules.library_offences(found, modules, NEVER_LIBRARIES)
    assert not offences, _report(offences)


def test_the_core_imports_only_down_its_layers(tree):
    modules, found = tree
    offences = rules.layer_offences(found, modules, CORE_LAYERS, BASE)
    assert not offences, _report(offences)


def test_no_private_name_is_imported_across_packages(tree):
    modules, found = tree
    offences = rules.private_offences(found, modules)
    assert not offences, _report(offences)


def test_no_import_cycle(tree):
    modules, found = tree
    offences = rules.cycle_offences(found, modules)
    assert not offences, _report(offences)


# --- the checker itself, on synthetic packages ----------------------------------------------------


def _write(root: Path, files: dict[str, str]) -> tuple[Path, ...]:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
    return tuple(sorted(p for p in root.iterdir() if p.is_dir()))


CLEAN = {
    "tirelake/__init__.py": "",
    "tirelake/errors.py": "class BadInputError(ValueError): ...\n",
    "tirelake/tracking.py": "import mlflow\n",
    "tirelake/rig/__init__.py": "",
    "tirelake/rig/spec.py": "from tirelake.errors import BadInputError\n",
    "tirelake/lake/__init__.py": "from .store import write\n",
    "tirelake/lake/store.py": "from .lease import LakeBusyError\ndef write(): ...\n",
    "tirelake/lake/lease.py": "from ..errors import BadInputError\nclass LakeBusyError(BadInputError): ...\n",
    "tirelake/features/__init__.py": "",
    "tirelake/features/extract.py": (
        "from typing import TYPE_CHECKING\n"
        "from tirelake.lake import store\n"
        "from tirelake.rig.spec import BadInputError\n"
        "if TYPE_CHECKING:\n"
        "    from tirelake.features.table import Table\n"
        "def _helper(): ...\n"
    ),
    "tirelake/features/table.py": "from tirelake.features.extract import _helper\n",
    "tirelake/flows/__init__.py": "",
    "tirelake/flows/train.py": (
        "def run():\n    from tirelake import tracking\n    from tirelake.features.extract import Table\n"
    ),
    "benchmarks/__init__.py": "",
    "benchmarks/bench.py": "from tirelake.features.extract import Table\nfrom benchmarks.common import _x\n",
    "benchmarks/common.py": "_x = 1\n",
}
SMALL_LAYERS = {
    "errors": frozenset(),
    "tirelake": frozenset(),
    "rig": frozenset(),
    "lake": frozenset(),
    "features": frozenset({"rig", "lake"}),
}
SMALL_NEVER = {**{core: frozenset({"flows", "tracking"}) for core in SMALL_LAYERS}, "tracking": {"flows"}}
SMALL_BASE = {"errors", "tirelake"}


def _all_offences(roots):
    modules = rules.module_files(roots)
    found = rules.imports(modules)
    return [
        *rules.unplaced_offences(found, modules, SMALL_LAYERS.keys() | {"flows", "tracking"}, "tirelake"),
        *rules.shell_offences(found, modules, SMALL_NEVER),
        *rules.library_offences(found, modules, dict.fromkeys(SMALL_LAYERS, frozenset({"mlflow"}))),
        *rules.layer_offences(found, modules, SMALL_LAYERS, SMALL_BASE),
        *rules.private_offences(found, modules),
        *rules.cycle_offences(found, modules),
    ]


def test_a_clean_package_passes(tmp_path):
    """Relative imports, a private name inside its own package, a TYPE_CHECKING back-import: all fine."""
    assert _all_offences(_write(tmp_path, CLEAN)) == []


def test_the_imports_are_resolved_as_python_would(tmp_path):
    modules = rules.module_files(_write(tmp_path, CLEAN))
    found = {(i.importer, i.target, i.line, i.type_only) for i in rules.imports(modules)}
    assert ("tirelake.lake", "tirelake.lake.store", 1, False) in found  # from .store import write
    assert ("tirelake.lake.lease", "tirelake.errors", 1, False) in found  # from ..errors import …
    assert ("tirelake.features.extract", "tirelake.lake.store", 2, False) in found  # a module by name
    assert ("tirelake.features.extract", "tirelake.features.table", 5, True) in found
    assert ("tirelake.flows.train", "tirelake.tracking", 2, False) in found  # lazy, from the root


@pytest.mark.parametrize(
    ("path", "text", "rule", "line"),
    [
        ("tirelake/rig/plots.py", "\n\ndef figure():\n    from tirelake.tracking import log\n", "shell", 4),
        ("tirelake/tracking.py", "import mlflow\nimport tirelake.flows\n", "shell", 2),
        ("tirelake/features/extract.py", "def load():\n    import mlflow.sklearn\n", "library", 2),
        ("tirelake/rig/plots.py", "from tirelake.features import extract\n", "layer", 1),
        ("tirelake/lake/scan.py", "def scan():\n    from ..features.extract import Table\n", "layer", 2),
        ("benchmarks/bench.py", "from tirelake.features.extract import _helper\n", "private", 1),
        ("tirelake/flows/train.py", "from tirelake.features.extract import Table, _helper\n", "private", 1),
        (
            "benchmarks/bench.py",
            "def mc():\n    from tirelake.features import extract\n    extract._helper()\n",
            "private",
            3,
        ),
        ("tirelake/lake/lease.py", "def lease():\n    from tirelake.lake.store import write\n", "cycle", 2),
        ("tirelake/steps/train.py", "", "unplaced", 1),
    ],
)
def test_each_rule_catches_its_offence(tmp_path, path, text, rule, line):
    offences = _all_offences(_write(tmp_path, {**CLEAN, path: text}))
    assert {(o.rule, o.path, o.line) for o in offences} >= {(rule, tmp_path / path, line)}
    assert {o.rule for o in offences} == {rule}, _report(offences)


def test_a_cycle_lists_every_import_round_it(tmp_path):
    files = {**CLEAN, "tirelake/lake/lease.py": "import tirelake.lake.store\nclass LakeBusyError: ...\n"}
    modules, found = _graph(_write(tmp_path, files))
    offences = rules.cycle_offences(found, modules)
    assert sorted((o.path.name, o.line) for o in offences) == [("lease.py", 1), ("store.py", 1)]
    assert "cycle: tirelake.lake.lease, tirelake.lake.store" in offences[0].message


def test_an_import_under_type_checking_is_no_cycle_but_still_a_layer_offence(tmp_path):
    text = "import typing\nif typing.TYPE_CHECKING:\n    from tirelake.features.extract import Table\n"
    modules, found = _graph(_write(tmp_path, {**CLEAN, "tirelake/lake/scan.py": text}))
    assert rules.cycle_offences(found, modules) == []
    assert [o.line for o in rules.layer_offences(found, modules, SMALL_LAYERS, SMALL_BASE)] == [3]


def _graph(roots):
    modules = rules.module_files(roots)
    return modules, rules.imports(modules)
