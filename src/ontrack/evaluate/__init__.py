"""Evaluation: scoring checkpoints or predictions files into evaluation directories.

Reports and plots read the per-sample tables that scoring writes; they never recompute metrics.
:func:`evaluate_checkpoint` and :func:`evaluate_predictions` write an evaluation directory (see
:mod:`ontrack.formats.evaluation.files`) as :class:`EvaluationOptions` say; they are imported on
first use, so importing this package stays light.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ontrack.evaluate.options import EvaluationOptions
    from ontrack.evaluate.run import evaluate_checkpoint, evaluate_predictions

__all__ = ["EvaluationOptions", "evaluate_checkpoint", "evaluate_predictions"]


def __getattr__(name: str) -> Any:
    if name == "EvaluationOptions":
        from ontrack.evaluate import options

        return options.EvaluationOptions
    if name in __all__:
        from ontrack.evaluate import run

        return getattr(run, name)
    raise AttributeError(f"module 'ontrack.evaluate' has no attribute {name!r}")
