"""Private modules stay private: only their own package imports them (lazy imports included).

A module whose dotted name has a ``_``-prefixed part (``ontrack.geometry._numba_kernels``,
``ontrack.losses._diversity_kernel``) belongs to the package above that part; another package
that needs what it does calls the owning package's public entry instead
(``ontrack.geometry.hinge_sums``, not the numba kernel), so each package can change its
internals alone.
"""

from __future__ import annotations

import ast

from tests.test_import_graph import SRC, _imports, _module_name


def owner(module: str) -> str | None:
    """The package a private module belongs to; None for a public module."""
    parts = module.split(".")
    for i, part in enumerate(parts[1:], start=1):
        if part.startswith("_") and not part.startswith("__"):
            return ".".join(parts[:i])
    return None


def private_imports_from_outside() -> list[str]:
    modules = {_module_name(p): p for p in SRC.rglob("*.py")}
    found = []
    for name, path in sorted(modules.items()):
        for dep in sorted(_imports(ast.parse(path.read_text())) & modules.keys()):
            package = owner(dep)
            if package is not None and name != package and not name.startswith(package + "."):
                found.append(f"{name} imports {dep}")
    return found


def test_no_package_imports_another_packages_private_module() -> None:
    assert private_imports_from_outside() == []


def test_the_owner_of_a_private_module() -> None:
    assert owner("ontrack.geometry._numba_kernels") == "ontrack.geometry"
    assert owner("ontrack._validation") == "ontrack"
    assert owner("ontrack.data.readers._geometry.x") == "ontrack.data.readers"
    assert owner("ontrack.geometry.search") is None
    assert owner("ontrack.__init__") is None
