"""Functions and modules stay readable: at most 80 lines a function, 500 lines a module.

The compiled kernels are exempt: a numba or Triton kernel is one loop nest that the compiler
sees whole, and splitting it would cost speed (their modules say so).
"""

from __future__ import annotations

import ast

from tests.test_import_graph import SRC

MAX_FUNCTION_LINES = 80
MAX_MODULE_LINES = 500
#: Modules of compiled kernels (``def`` to end, docstring included, is what counts elsewhere).
KERNEL_MODULES = {"geometry/_numba_kernels.py", "geometry/_triton_kernels.py"}


def _sources() -> dict[str, str]:
    return {str(p.relative_to(SRC)): p.read_text() for p in sorted(SRC.rglob("*.py"))}


def long_functions(sources: dict[str, str]) -> list[str]:
    """``"module:function (N lines)"`` for every function over the limit outside the kernels."""
    found = []
    for name, text in sources.items():
        if name in KERNEL_MODULES:
            continue
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = (node.end_lineno or node.lineno) - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    found.append(f"{name}:{node.name} ({lines} lines)")
    return found


def long_modules(sources: dict[str, str]) -> list[str]:
    """``"module (N lines)"`` for every module over the limit outside the kernels."""
    return [
        f"{name} ({text.count(chr(10))} lines)"
        for name, text in sources.items()
        if name not in KERNEL_MODULES and text.count("\n") > MAX_MODULE_LINES
    ]


def test_no_long_function_or_module() -> None:
    sources = _sources()
    assert set(KERNEL_MODULES) <= set(sources), "the exempt kernels exist"
    assert long_functions(sources) == []
    assert long_modules(sources) == []


def test_the_checks_count_lines() -> None:
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    long = f"def f():\n{body}\n"
    assert long_functions({"m.py": long}) == [f"m.py:f ({MAX_FUNCTION_LINES + 1} lines)"]
    assert long_functions({"geometry/_numba_kernels.py": long}) == []
    assert long_modules({"m.py": "x = 1\n" * (MAX_MODULE_LINES + 1)}) == [
        f"m.py ({MAX_MODULE_LINES + 1} lines)"
    ]
