"""Every code path a DVC stage runs is one of the stage's deps, so `dvc repro` never returns stale results.

A stage's command is ``tirelake <sub-command> …``; the code it runs is the sub-command's function
in ``tirelake.cli`` (its whole module, and the CLI package's top-level imports), and then,
transitively, every ``tirelake`` module those import — lazily inside functions too, since a
lazy import is still run. Each such file must sit under one of the stage's ``deps``. Static
(the import statements), so it over-approximates: a module imported but not run still counts,
which costs a rerun, never a stale result.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "src"


def _module_file(name: str) -> Path | None:
    base = SRC.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _with_packages(name: str) -> list[str]:
    """``a.b.c`` imports ``a``, ``a.b`` and ``a.b.c``."""
    parts = name.split(".")
    return [".".join(parts[: i + 1]) for i in range(len(parts))]


def _imports(nodes: list[ast.AST], package: str) -> set[str]:
    """The ``tirelake`` modules the import statements among ``nodes`` (walked) name."""
    found: set[str] = set()
    for top in nodes:
        for node in ast.walk(top):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names if a.name.split(".")[0] == "tirelake"}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join([*anchor, base] if base else anchor)
                if base.split(".")[0] != "tirelake":
                    continue
                found.add(base)
                # ``from tirelake.features import calibration``: a submodule, not an attribute
                found |= {f"{base}.{a.name}" for a in node.names if _module_file(f"{base}.{a.name}")}
    return {m for name in found for m in _with_packages(name) if _module_file(m)}


def _closure(start: set[str]) -> set[Path]:
    seen: set[str] = set()
    todo = sorted(start)
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        path = _module_file(name)
        assert path is not None, name
        package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
        todo.extend(_imports([ast.parse(path.read_text())], package) - seen)
    return {_module_file(name) for name in seen}  # type: ignore[misc]


def _command_entry(sub_command: str) -> set[str]:
    """The modules the sub-command's CLI module (all of it: its helpers run too) and cli/__init__ import."""
    cli = SRC / "tirelake" / "cli"
    for path in sorted(cli.glob("*.py")):
        tree = ast.parse(path.read_text())
        registers = any(
            isinstance(node, ast.Call)
            and getattr(node.func, "attr", "") == "command"
            and node.args
            and getattr(node.args[0], "value", None) == sub_command
            for node in ast.walk(tree)
        )  # both ``@app.command("x")`` and ``app.command("x")(function)``
        if registers:
            module = f"tirelake.cli.{path.stem}"
            cli_top = [
                n
                for n in ast.parse((cli / "__init__.py").read_text()).body
                if isinstance(n, ast.Import | ast.ImportFrom)
            ]
            return (
                _imports([tree], "tirelake.cli")
                | _imports(cli_top, "tirelake.cli")
                | set(_with_packages(module))
            )
    raise AssertionError(f"no tirelake sub-command {sub_command!r} in src/tirelake/cli")


def _stages() -> list[tuple[str, str, list[str]]]:
    document = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    out = []
    for name, entry in document["stages"].items():
        stage = entry.get("do", entry)  # a foreach stage's template
        sub_command = stage["cmd"].split()[1]
        deps = [d for d in stage.get("deps", []) if isinstance(d, str)]
        out.append((name, sub_command, deps))
    return out


@pytest.mark.parametrize(("stage", "sub_command", "deps"), _stages(), ids=[s[0] for s in _stages()])
def test_a_stage_lists_every_module_its_command_runs(stage: str, sub_command: str, deps: list[str]) -> None:
    covered = [ROOT / d for d in deps]
    runs = _closure(_command_entry(sub_command))
    missing = sorted(
        str(p.relative_to(ROOT)) for p in runs if not any(p == d or d in p.parents for d in covered)
    )
    assert not missing, f"dvc.yaml stage {stage!r} runs code it does not list in deps: {missing}"


@pytest.mark.parametrize(("stage", "sub_command", "deps"), _stages(), ids=[s[0] for s in _stages()])
def test_every_dep_exists(stage: str, sub_command: str, deps: list[str]) -> None:
    code = [d for d in deps if d.startswith("src/")]
    assert all((ROOT / d).exists() for d in code), [d for d in code if not (ROOT / d).exists()]


def test_the_closure_follows_lazy_and_relative_imports() -> None:
    """The checker itself: a lazy import inside a function and a submodule import are followed."""
    featurize = _closure(_command_entry("featurize"))
    assert SRC / "tirelake" / "features" / "calibration.py" in featurize
    assert SRC / "tirelake" / "steps" / "featurize.py" in featurize
    assert SRC / "tirelake" / "models" / "nn.py" not in featurize  # training code is not featurize's
