"""The package's layers: every import goes down the stated order and private modules stay private.

The order below is the architecture (README, Layout): a module may import its own package and
the packages before it, never one after it. Lazy imports (inside functions) and
``TYPE_CHECKING`` imports count: a lazy import that reaches up is still a dependency of the
design. ``__main__`` modules are entry points and may reach the command line.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap

import pytest

from tests.test_import_graph import SRC, _imports, _module_name

#: Top-level parts of ``ontrack``, lowest first; the names in one tuple form one layer.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("_arrow", "_lazy", "_limits", "_validation", "io", "progress"),
    ("formats",),
    ("geometry",),
    ("maps",),
    ("losses",),
    ("metrics",),
    ("data",),
    ("attack",),
    ("models",),
    ("training",),
    ("scoring",),
    ("evaluate",),
    ("reporting",),
    ("viz",),
    ("studies",),
    ("demo",),
    ("bench",),
    ("cli",),
)
PACKAGES = {_module_name(p) for p in SRC.rglob("__init__.py")}
RANK = {name: rank for rank, layer in enumerate(LAYERS) for name in layer}
#: Packages of the data layer (and below) must import without these (the base install).
HEAVY_FOR_THE_DATA_LAYER = ("lightning", "matplotlib")


def _top(module: str) -> str | None:
    """``"ontrack.data.cache.shards"`` -> ``"data"``; the root package itself -> ``None``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _sources() -> dict[str, ast.Module]:
    return {_module_name(p): ast.parse(p.read_text()) for p in SRC.rglob("*.py")}


def upward_imports(modules: dict[str, ast.Module]) -> list[str]:
    """``"importer -> imported"`` for every import that goes up the layer order."""
    found = []
    for name, tree in modules.items():
        top = _top(name)
        if top is None or name.endswith(".__main__"):
            continue
        assert top in RANK, f"{name}: package {top!r} has no place in LAYERS"
        for dep in _imports(tree):
            dep_top = _top(dep) if dep.startswith("ontrack.") else None
            if dep_top in RANK and RANK[dep_top] > RANK[top]:
                found.append(f"{name} -> {dep}")
    return sorted(found)


def _owner_of_private(dotted: str, packages: frozenset[str] = frozenset()) -> str | None:
    """The package a private module or name belongs to, or ``None`` when nothing is private.

    A private module belongs to the package that holds it (``"a.b._c.d"`` -> ``"a.b"``); a
    private name of a module (``"a.b.m._f"``, ``a.b.m`` not a package) to the package that
    holds the module (``"a.b"``): its siblings may share it, other packages may not.
    """
    parts = dotted.split(".")
    for k, part in enumerate(parts):
        if part.startswith("_") and not part.startswith("__"):
            holder = ".".join(parts[:k])
            is_module = k > 1 and holder not in packages
            return (
                ".".join(parts[: k - 1]) if is_module and not _is_private(parts[k - 1]) else holder
            )
    return None


def _is_private(part: str) -> bool:
    return part.startswith("_") and not part.startswith("__")


def private_imports(modules: dict[str, ast.Module]) -> list[str]:
    """Imports of a private module (or a private name) from outside the package that owns it."""
    packages = frozenset(PACKAGES)
    found = []
    for name, tree in modules.items():
        for dep in _imports(tree):
            if not dep.startswith("ontrack"):
                continue
            owner = _owner_of_private(dep, packages)
            if owner is not None and not (name == owner or name.startswith(owner + ".")):
                found.append(f"{name} -> {dep}")
    return sorted(found)


def test_every_import_goes_down_the_layers() -> None:
    modules = _sources()
    assert {_top(m) for m in modules} - {None} == set(RANK), "LAYERS lists every package"
    assert upward_imports(modules) == []


def test_no_module_imports_another_packages_private_module() -> None:
    assert private_imports(_sources()) == []


def test_the_checks_see_what_they_forbid() -> None:
    tree = ast.parse("from ontrack.cli import main\nfrom ontrack.geometry._kernels import k\n")
    assert upward_imports({"ontrack.data.x": tree}) == [
        "ontrack.data.x -> ontrack.cli",
        "ontrack.data.x -> ontrack.cli.main",
    ]
    assert upward_imports({"ontrack.cli.__main__": tree}) == []
    assert private_imports({"ontrack.losses.x": tree}) == [
        "ontrack.losses.x -> ontrack.geometry._kernels",
        "ontrack.losses.x -> ontrack.geometry._kernels.k",
    ]
    assert private_imports({"ontrack.geometry.search": tree}) == []
    sibling = ast.parse("from ontrack.maps.boundary import _as_points\n")  # a made-up sibling
    assert private_imports({"ontrack.maps.centerlines": sibling}) == []
    assert private_imports({"ontrack.data.x": sibling}) == [
        "ontrack.data.x -> ontrack.maps.boundary._as_points"
    ]
    assert _owner_of_private("ontrack._validation") == "ontrack"


@pytest.mark.parametrize("package", ["ontrack.data", "ontrack.formats"])
def test_the_data_layer_imports_neither_lightning_nor_matplotlib(package: str) -> None:
    """Importing every module of the data layer (and below) leaves the heavy extras unloaded."""
    script = textwrap.dedent(
        f"""
        import importlib, pkgutil, sys
        import {package} as root
        for info in pkgutil.walk_packages(root.__path__, root.__name__ + "."):
            if not info.name.endswith("__main__"):
                importlib.import_module(info.name)
        print(",".join(m for m in {HEAVY_FOR_THE_DATA_LAYER!r} if m in sys.modules))
        """
    )
    loaded = subprocess.run(
        [sys.executable, "-c", script], check=True, capture_output=True, text=True
    ).stdout.strip()
    assert loaded == "", f"importing {package} loaded {loaded}"


def test_scoring_a_predictions_file_imports_no_torchmetrics() -> None:
    """The evaluation of prediction files loads neither torchmetrics nor what it pulls in."""
    script = textwrap.dedent(
        """
        import sys
        import ontrack.evaluate.run, ontrack.metrics, ontrack.scoring.scores
        print(",".join(m for m in ("torchmetrics", "lightning") if m in sys.modules))
        import ontrack.metrics as metrics
        metrics.TrajectoryMetrics  # loaded on first use
        print("torchmetrics" in sys.modules)
        """
    )
    lines = subprocess.run(
        [sys.executable, "-c", script], check=True, capture_output=True, text=True
    ).stdout.split("\n")
    assert lines[0] == "", f"scoring imports {lines[0]}"
    assert lines[1] == "True"


def test_reporting_imports_no_torch() -> None:
    """``ontrack report`` reads evaluations and the metric registry's descriptions only."""
    script = textwrap.dedent(
        """
        import sys
        import ontrack.reporting, ontrack.formats.evaluation.reading
        from ontrack.metrics import PAPER_METRICS, metric_spec
        labels = [metric_spec(m).label for m in PAPER_METRICS]
        print("torch" in sys.modules, "minADE" in labels)
        import ontrack.metrics as metrics
        offroad = metrics.METRICS["offroad"]  # the functions load on first use
        print("torch" in sys.modules, offroad is metric_spec("offroad").function)
        """
    )
    lines = subprocess.run(
        [sys.executable, "-c", script], check=True, capture_output=True, text=True
    ).stdout.split("\n")
    assert lines[0] == "False True", f"reporting imports torch: {lines[0]}"
    assert lines[1] == "True True"
