"""The package's layering: each part of qmanip imports only parts below it (lazy imports inside
functions included), so the library never reaches up into the experiments or the CLI."""

import ast
import os
from pathlib import Path

import pytest

import qmanip

ROOT = Path(qmanip.__file__).resolve().parent

#: Bottom to top: the packages (and the root's own helper modules), in eight layers. A module may
#: import its own part and the parts before it only: within a layer too, in the order given
#: (``bounds`` reads ``solve``; ``domains`` reads ``fidelity``, ``gym`` reads both).
LAYERS = [
    ["errors", "_atomic", "_memory", "_version", "_defaults", "_named", "_deprecate"],
    ["model"],
    ["kernels"],
    ["solve", "bounds"],
    ["fidelity", "domains", "gym"],
    ["learning"],
    ["experiments"],
    ["cli", "envs"],  # envs: the one-release shim of qmanip.gym.registry
]
RANK = {part: i for i, part in enumerate(p for layer in LAYERS for p in layer)}


def _part(module: str) -> str | None:
    """``qmanip.learning.loop`` -> ``learn``; ``qmanip`` itself -> None."""
    bits = module.split(".")
    return bits[1] if bits[0] == "qmanip" and len(bits) > 1 else None


def _is_module(name: str) -> bool:
    path = ROOT.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").exists() or (path / "__init__.py").exists()


def _imports(source: str, module: str, is_package: bool = False) -> set[str]:
    """Absolute names of the qmanip modules that ``source`` (the text of ``module``) imports,
    anywhere in the file."""
    package = module.split(".") if is_package else module.split(".")[:-1]
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("qmanip")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if not mod.startswith("qmanip"):
                continue
            out.add(mod)
            if mod == "qmanip" or node.module is None:  # `from .. import domains`: modules only
                out |= {f"{mod}.{a.name}" for a in node.names if _is_module(f"{mod}.{a.name}")}
    return out


def _upward(module: str, names: set[str]) -> list[str]:
    me = _part(module)
    return sorted(n for n in names if _part(n) not in (None, me) and RANK.get(_part(n), len(LAYERS)) > RANK[me])


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        if path == ROOT / "__init__.py":
            continue  # the facade re-exports every layer
        parts = path.relative_to(ROOT.parent).with_suffix("").parts
        package = parts[-1] == "__init__"
        yield ".".join(parts[:-1] if package else parts), path, package


def test_every_part_has_a_layer():
    parts = {_part(name) for name, _, _ in _modules()} - {None}
    assert parts <= set(RANK), f"parts without a layer: {sorted(parts - set(RANK))}"
    assert len(LAYERS) <= 8


def test_the_folders_are_the_layers():
    """Every part past the root's helpers is a package (a folder a newcomer sees with ``ls``), but
    for the one-release shim."""
    for part in RANK:
        if part.startswith("_") or part in ("errors", "envs"):
            assert (ROOT / f"{part}.py").is_file(), part
        else:
            assert (ROOT / part / "__init__.py").is_file(), part


#: mutmut (``mutants/``) rewrites every function of the files it mutates into trampolines: the
#: tests of the source text's own shape do not apply to that copy.
UNDER_MUTMUT = pytest.mark.skipif("MUTANT_UNDER_TEST" in os.environ, reason="mutmut rewrites the sources")


@UNDER_MUTMUT
def test_no_source_file_is_over_about_600_lines():
    long = {str(f.relative_to(ROOT)): n for f in ROOT.rglob("*.py")
            if (n := len(f.read_text().splitlines())) > 650}
    assert not long, long


def test_imports_point_down_only():
    wrong = []
    for name, path, package in _modules():
        wrong += [f"{name} imports {n}" for n in _upward(name, _imports(path.read_text(), name, package))]
    assert not wrong, "imports pointing up:\n" + "\n".join(wrong)


def test_the_check_catches_upward_imports_in_every_form():
    for text in ("from ..experiments import plots", "from .. import cli", "import qmanip.experiments.report",
                 "def f():\n    from ..envs import make_env"):
        names = _imports(text, "qmanip.learning.train")
        assert _upward("qmanip.learning.train", names), text
    assert not _upward("qmanip.learning.train", _imports("from ..bounds import qm_bounds\nfrom . import loop",
                                                      "qmanip.learning.train"))
    assert "qmanip.learning.loop" in _imports("from .loop import run_batch", "qmanip.learning", is_package=True)


@UNDER_MUTMUT
def test_no_function_takes_more_than_eight_positional_parameters():
    """Records (NamedTuples) group what a kernel reads; Python entry points take options by keyword."""
    wide = []
    for f in sorted(ROOT.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.FunctionDef):
                names = [a.arg for a in node.args.posonlyargs + node.args.args]
                if len([n for n in names if n not in ("self", "cls")]) > 8:
                    wide.append(f"{f.relative_to(ROOT)}:{node.lineno} {node.name}")
    assert not wide, "functions with more than 8 positional parameters: " + ", ".join(wide)
