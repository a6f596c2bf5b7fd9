"""The package's layering and size rules (docs/architecture.md).

* **One-way imports.** Every module of ``bayes_bw`` belongs to one layer of
  :data:`LAYERS`; a module imports only modules of lower layers, or modules of its
  own package (``bayes_bw.estimate.*`` among themselves). Lazy imports inside
  functions count too: a lazy import that climbs a layer is the same coupling,
  only hidden.
* **Sizes.** No module over :data:`MAX_MODULE_LINES` lines and no function over
  :data:`MAX_FUNCTION_LINES` lines (docstrings counted), unless the module's docstring gives the
  reason under a line starting ``Size:``.

A new module must be given a layer here: an unknown module fails the test, so
the table stays the map of the package.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import bayes_bw

ROOT = Path(bayes_bw.__file__).parent

#: Layer of each module or package, lowest first. A key names a module
#: (``bayes_bw.data``) or a package (``bayes_bw.estimate``: every module in it).
LAYERS: dict[str, int] = {
    # 0: leaf utilities, no bayes_bw imports
    "bayes_bw.exceptions": 0,
    "bayes_bw._validation": 0,
    "bayes_bw._io": 0,
    "bayes_bw._staging": 0,
    "bayes_bw._version": 0,
    "bayes_bw._format": 0,
    # 1: compiled kernels and array-level helpers
    "bayes_bw.models._kernels": 1,
    "bayes_bw.models._oscillator_kernels": 2,
    "bayes_bw._arviz": 1,
    "bayes_bw.plots": 1,
    # 2: inputs; kernels built on the hysteresis kernels
    "bayes_bw.excitation": 2,
    # 3: models
    "bayes_bw.models": 3,
    # 4: the one input model built from a record
    "bayes_bw.input_model": 4,
    "bayes_bw.force_record": 4,
    # 5-6: records, then the bundled ones
    "bayes_bw.data": 5,
    "bayes_bw.datasets": 6,
    "bayes_bw.hysteretic_benchmark": 6,
    # 7: estimators and likelihoods
    "bayes_bw.estimate": 7,
    "bayes_bw.likelihood": 7,
    "bayes_bw.oscillator_fit": 7,
    # 8: statistics of chains and runs
    "bayes_bw.diagnostics": 8,
    # 9-10: the posterior sampler: run loop, HDF5 backend and results, then sample()
    "bayes_bw._backend": 9,
    "bayes_bw._independence": 9,
    "bayes_bw._run": 9,
    "bayes_bw._start": 9,
    "bayes_bw.results": 9,
    "bayes_bw.sampler": 10,
    "bayes_bw.oscillator_posterior": 10,
    "bayes_bw.lfo": 10,
    # 11: applications of the posterior
    "bayes_bw.joint": 11,
    "bayes_bw.compare": 11,
    "bayes_bw.sensitivity": 11,
    "bayes_bw.reproduce": 11,
    "bayes_bw.report": 11,
    "bayes_bw.eiv_posterior": 11,
    "bayes_bw.joint_run": 12,
    # 12-13: run directories of joint fits, then many records
    "bayes_bw.batch": 13,
    # 14-15: the package's namespace, then the command line
    "bayes_bw": 14,
    "bayes_bw.cli": 15,
}

MAX_MODULE_LINES = 800
MAX_FUNCTION_LINES = 120


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


def _owner(name: str) -> str | None:
    """The key of :data:`LAYERS` that ``name`` belongs to (longest prefix)."""
    best = None
    for key in LAYERS:
        if name == key or name.startswith(key + "."):
            if best is None or len(key) > len(best):
                best = key
    return best


def _imports(name: str, path: Path):
    """(line, imported bayes_bw module) for every import in a module, lazy ones too."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    typing_only = {id(n) for block in ast.walk(tree) if _is_type_checking(block) for n in ast.walk(block)}
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "bayes_bw":
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] != "bayes_bw":
                continue
            # ``from . import x`` / ``from .pkg import sub``: the imported name may be a module
            for alias in node.names:
                sub = f"{mod}.{alias.name}"
                yield node.lineno, sub if _is_module(sub) else mod


def _is_type_checking(node) -> bool:
    """``if TYPE_CHECKING:`` -- imports for annotations only, never executed."""
    return isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING"


def _is_module(name: str) -> bool:
    rel = Path(*name.split("."))
    return (ROOT.parent / rel).with_suffix(".py").is_file() or (ROOT.parent / rel / "__init__.py").is_file()


MODULES = list(_modules())


def test_every_module_has_a_layer():
    missing = [name for name, _ in MODULES if _owner(name) is None]
    assert not missing, f"give these modules a layer in LAYERS: {missing}"


@pytest.mark.parametrize("name,path", MODULES, ids=[m for m, _ in MODULES])
def test_imports_go_down_the_layers(name, path):
    own = _owner(name)
    if own is None:
        pytest.skip("no layer (reported by test_every_module_has_a_layer)")
    bad = []
    for line, target in _imports(name, path):
        other = _owner(target)
        if other is None or other == own:
            continue
        if LAYERS[other] >= LAYERS[own]:
            bad.append(f"{path.name}:{line} imports {target} (layer {LAYERS[other]} >= {LAYERS[own]})")
    assert not bad, f"{name} (layer {LAYERS[own]}) climbs: " + "; ".join(bad)


def _code_lines(node) -> int:
    """Lines of a function from its ``def`` to its end, its docstring included."""
    return node.end_lineno - node.lineno + 1


def _size_reason(path: Path) -> bool:
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8"))) or ""
    return any(line.startswith("Size:") for line in doc.splitlines())


@pytest.mark.parametrize("name,path", MODULES, ids=[m for m, _ in MODULES])
def test_sizes(name, path):
    text = path.read_text(encoding="utf-8")
    if _size_reason(path):
        return
    lines = len(text.splitlines())
    assert lines <= MAX_MODULE_LINES, f"{name}: {lines} lines > {MAX_MODULE_LINES} and no 'Size:' reason"
    long = [
        f"{node.name} ({_code_lines(node)} lines, line {node.lineno})"
        for node in ast.walk(ast.parse(text))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and _code_lines(node) > MAX_FUNCTION_LINES
    ]
    assert not long, f"{name}: functions over {MAX_FUNCTION_LINES} lines: {long}"


def test_the_layer_check_can_fail(tmp_path):
    """Negative control: a lower module that imports a higher one is reported."""
    fake = tmp_path / "fake.py"
    fake.write_text("from bayes_bw.sampler import sample\n", encoding="utf-8")
    found = list(_imports("bayes_bw.data", fake))
    assert found == [(1, "bayes_bw.sampler")]
    assert LAYERS[_owner(found[0][1])] > LAYERS[_owner("bayes_bw.data")]
