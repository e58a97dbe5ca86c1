"""The package's layering, checked on its source: sub-packages import only the layers below them, no
name beginning with ``_`` crosses a module boundary, and what other layers use of a model is its
public contract (:class:`ccrlib.model.contract.StaticModel` and the documented attributes).

Layers, bottom up: the foundation modules (``ccrlib.paths``, ``ccrlib.paper``, ``ccrlib.builds``), ``model``, ``solve``,
``data``, ``learn``, and on top, side by side, ``studies`` (the code of single studies) and ``study``
(the pipeline: runner, profiles, tables, the book). The two top packages both build on the library
and neither imports the other: a study does not depend on how notebooks are run or pages built, and
the pipeline runs any notebook without knowing a study's code.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import ccrlib
from ccrlib.model.chain import ChainModel
from ccrlib.model.contract import StaticModel

PACKAGE = Path(ccrlib.__file__).resolve().parent
# Bottom up; the packages of one level may not import each other.
LAYERS = [{"model"}, {"solve"}, {"data"}, {"learn"}, {"studies", "study"}]
FOUNDATION = {"paths", "paper", "builds"}
SOURCES = sorted(p for p in PACKAGE.rglob("*.py") if p.parent != PACKAGE or p.stem in FOUNDATION)


def _module(path: Path) -> list[str]:
    return list(path.relative_to(PACKAGE).with_suffix("").parts)


def _imports(path: Path):
    """(target module parts, imported names, line) of every ccrlib import in a file."""
    tree = ast.parse(path.read_text())
    here = _module(path)[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[:len(here) - node.level + 1]
                target = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "ccrlib":
                target = node.module.split(".")[1:]
            else:
                continue
            yield target, [a.name for a in node.names], node.lineno
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "ccrlib":
                    yield a.name.split(".")[1:], [], node.lineno


def _layer(parts: list[str]) -> int:
    """Index of a module's layer: -1 for the foundation and the top-level package."""
    return next((i for i, level in enumerate(LAYERS) if parts and parts[0] in level), -1)


def test_every_subpackage_has_a_layer():
    packages = {p.parent.relative_to(PACKAGE).parts[0] for p in SOURCES if p.parent != PACKAGE}
    assert packages == set().union(*LAYERS), "LAYERS and the sub-packages of ccrlib differ"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: "/".join(_module(p)))
def test_nothing_imports_upward(path):
    own = _layer(_module(path))
    for target, _, line in _imports(path):
        assert _layer(target) <= own, f"{path.name}:{line} imports ccrlib.{'.'.join(target)}, a layer above"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: "/".join(_module(p)))
def test_no_package_imports_a_sibling_of_its_level(path):
    """``studies`` and ``study`` share the top level: neither imports the other."""
    here = _module(path)
    for target, _, line in _imports(path):
        sibling = target and target[0] != here[0] and _layer(target) == _layer(here) >= 0
        assert not sibling, f"{path.name}:{line} imports ccrlib.{'.'.join(target)}, a package beside its own"


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: "/".join(_module(p)))
def test_no_private_name_is_imported_from_another_module(path):
    for target, names, line in _imports(path):
        private = [n for n in names if n.startswith("_") and not n.startswith("__")]
        assert not private, f"{path.name}:{line} imports {private} from ccrlib.{'.'.join(target)}"


# What other layers may use of a model beyond the contract: a ChainModel's structure (rods, their
# coordinates and bases, the poses of all stations, the tendons' lengths), documented on ChainModel,
# which the initial guesses, the shooting reference, the data generation and the plots need.
CHAIN_MODEL_EXTRAS = {"params", "rod_names", "slices", "bases_of_rods", "free_rods", "tips", "stack", "poses",
                      "tendon_lengths", "marker_jacobian", "kinematic_structure"}
# Modules that need those (a ChainModel); every other solver module uses the contracts alone.
CHAIN_MODEL_USERS = {("solve", "guesses"), ("solve", "shooting")}


def _names(protocol) -> set[str]:
    return {n for n in vars(protocol) if not n.startswith("_")} | set(protocol.__annotations__)


def _contract_names() -> set[str]:
    return _names(StaticModel) | CHAIN_MODEL_EXTRAS


def test_the_contract_is_small():
    """What a model is fits in a reader's head: sizes and names, input checks, one evaluation entry,
    the residual, the actuation and the kinematics (17 names; speed internals stay inside the model)."""
    names = _names(StaticModel)
    assert len(names) <= 17, sorted(names)
    assert not names & {"traced", "batch_block", "fast_single_input", "state_block", "force_block", "project",
                        "kkt_block", "residual_block", "residual_batched"}


def _module_name(path: Path) -> str:
    parts = _module(path)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _import_graph() -> dict[str, set[str]]:
    """Module -> the ccrlib modules it imports (at any level of the file, function bodies included)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        out = set()
        for target, names, _ in _imports(path):
            t = ".".join(target)
            for n in names:             # `from .pkg import module` imports that module
                if f"{t}.{n}".strip(".") in modules:
                    out.add(f"{t}.{n}".strip("."))
            if t in modules:
                out.add(t)
        graph[name] = out - {name}
    return graph


def test_the_import_graph_has_no_circle():
    """No module reaches itself through imports, function-level ones included (they would only hide
    a circle). The top-level package and the packages' __init__ files re-export and are left out."""
    graph = {m: {t for t in ts if t and "." in t or t in ("paths", "paper")}
             for m, ts in _import_graph().items() if m and "." in m or m in ("paths", "paper")}
    packages = {m for m in graph if (PACKAGE / m.replace(".", "/")).is_dir()}
    graph = {m: ts - packages for m, ts in graph.items() if m not in packages}
    state: dict[str, int] = {}

    def visit(m, path):
        state[m] = 1
        for t in sorted(graph.get(m, ())):
            if state.get(t) == 1:
                raise AssertionError("import circle: " + " -> ".join(path[path.index(t):] + [t]))
            if t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


#: Solve modules that build models from a description (the real TDCR's calibration makes its model at
#: each trial of the parameters): they may read and load descriptions, still import no model class.
MODEL_BUILDERS = {"tdcr_calibration.py"}
BUILDER_IMPORTS = {("model", "platform"): {"load_platform"}, ("model", "description"): {"read_description"}}


def test_the_solvers_dispatch_on_the_contract_not_on_a_model_class():
    """No solver module imports a concrete model class (ChainModel, DisplacementDrivenModel)."""
    for path in sorted((PACKAGE / "solve").glob("*.py")):
        for target, names, line in _imports(path):
            builder = path.name in MODEL_BUILDERS and set(names) <= BUILDER_IMPORTS.get(tuple(target), set())
            assert target[:1] != ["model"] or target == ["model", "contract"] or target == ["model", "lie"] \
                or builder, f"{path.name}:{line} imports ccrlib.{'.'.join(target)} {names}"


def test_the_displacement_driven_contract_exists():
    from ccrlib.model.contract import DisplacementDrivenContract

    model = ccrlib.load_platform("tdcr_mocap")
    for name in _names(DisplacementDrivenContract):
        assert hasattr(model, name), name


def test_the_documented_attributes_exist():
    model = ccrlib.make_platform()
    for name in _contract_names():
        assert hasattr(model, name), name
    assert all(hasattr(ChainModel, n) or hasattr(model, n) for n in vars(StaticModel) if not n.startswith("_"))


# learn/networks.py's ``model`` is a network, not a static model.
@pytest.mark.parametrize("path", [p for p in SOURCES if _module(p)[0] in ("solve", "data", "learn", "studies", "study")
                                  and _module(p) != ["learn", "networks"]], ids=lambda p: "/".join(_module(p)))
def test_other_layers_use_only_the_model_contract(path):
    """Every ``model.x`` (also ``nominal.x``, ``fine.x``, ``twin.x``) outside ccrlib.model is a contract
    name; only the modules that need a ChainModel's structure use its documented extras."""
    tree = ast.parse(path.read_text())
    from ccrlib.model.contract import CompiledContract, DisplacementDrivenContract

    chain = tuple(_module(path)[:2]) in CHAIN_MODEL_USERS or _module(path)[0] != "solve"
    allowed = (_contract_names() if chain else _names(StaticModel)) | _names(DisplacementDrivenContract) \
        | _names(CompiledContract)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) \
                and node.value.id in ("model", "nominal", "fine", "twin"):
            assert node.attr in allowed, f"{path.name}:{node.lineno} uses {node.value.id}.{node.attr}"
