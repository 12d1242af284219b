"""What both report builders share: metrics shown, rows matched across evaluations, Table II units.

Rows of two evaluations are matched on their key (``sample_id`` and the attack columns); the
unit of the Table II statistics is the sample, each sample's attacked value being the mean over
its attacked variants (:func:`attacked_means`).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np
from numpy.typing import NDArray
from scipy.stats import DegenerateDataWarning

from ontrack.formats.evaluation.reading import Evaluation
from ontrack.reporting.paper import TABLE1_METRICS
from ontrack.reporting.tables import COLUMNS


class Bootstrap(TypedDict):
    """The bootstrap settings every interval of a report uses."""

    resamples: int
    seed: int


@contextmanager
def quiet_statistics() -> Iterator[None]:
    """Silence the warnings of degenerate statistics while a report is computed.

    Resamples with a zero baseline mean give infinite changes (reported as such), and constant
    values a zero-width interval: neither needs a warning.
    """
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", DegenerateDataWarning)
        yield


def attack_protocol_of(evaluations: Sequence[Evaluation]) -> str | None:
    """The one attack protocol of the evaluations with attacked rows (None: no such evaluation).

    Raises:
        ValueError: naming the evaluations when they were attacked under different protocols
            (their Table II values measure different things and are not compared).
    """
    found: dict[str, list[str]] = {}
    for e in evaluations:
        if (protocol := e.attack_protocol) is not None:
            found.setdefault(protocol, []).append(e.name)
    if len(found) > 1:
        detail = "; ".join(f"{p}: {', '.join(names)}" for p, names in found.items())
        raise ValueError(
            f"the evaluations were attacked under different protocols ({detail}); their "
            "Table II values measure different things: report each protocol on its own"
        )
    return next(iter(found), None)


def present_metrics(evaluations: Sequence[Evaluation]) -> list[str]:
    """The metrics a report shows, in :data:`COLUMNS` order.

    The paper's Table I metrics always; the others where some evaluation has a finite value on
    an original-scene row.
    """
    return [
        m
        for m in COLUMNS
        if m in TABLE1_METRICS
        or any(np.isfinite(e.values(m)[e.original]).any() for e in evaluations)
    ]


def index_of(labels: NDArray[Any], mask: NDArray[np.bool_]) -> dict[str, int]:
    """``str(label)`` -> row index over the rows of ``mask`` (the last row wins a repeat)."""
    return {str(labels[i]): int(i) for i in np.flatnonzero(mask)}


def matched_rows(
    base: Evaluation, other: Evaluation, mask_base: NDArray[np.bool_], mask_other: NDArray[np.bool_]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Row indices of the rows both hold (same key), in the baseline's order."""
    other_index = index_of(other.keys, mask_other)
    ib, io_ = [], []
    for i in np.flatnonzero(mask_base):
        j = other_index.get(str(base.keys[i]))
        if j is not None:
            ib.append(int(i))
            io_.append(j)
    return np.asarray(ib, dtype=np.int64), np.asarray(io_, dtype=np.int64)


def attacked_means(e: Evaluation, rows: NDArray[np.bool_] | None = None) -> dict[str, float]:
    """sample_id -> the mean Offroad over that sample's attacked variants (finite values only).

    The unit of the Table II statistics: a sample's variants share its scene and its model
    inputs, so resampling them as independent draws would give too narrow intervals.

    Args:
        e: the evaluation.
        rows: ``(R,)`` restrict to these rows (one attack kind, say); all attacked rows when
            None. Original rows are never included.
    """
    off = e.values("offroad")
    keep = ~e.original & np.isfinite(off)
    if rows is not None:
        keep &= rows
    sums: dict[str, list[float]] = {}
    for i in np.flatnonzero(keep):
        sums.setdefault(str(e.sample_id[i]), []).append(float(off[i]))
    return {s: float(np.mean(v)) for s, v in sums.items()}


@dataclass(frozen=True)
class AttackedSamples:
    """One evaluation's Table II values, one per sample (its attacked variants averaged).

    Attributes:
        means: sample_id -> mean attacked Offroad (:func:`attacked_means`).
        original: ``(S,)`` Offroad on the original scene of the samples with attacked values
            and an original row.
        attacked: ``(S,)`` those samples' attacked means, in the same order.
        against_baseline: ``(P,)`` the baseline's attacked means of the samples both attacked
            (in the baseline's order) and ``(P,)`` this evaluation's of the same samples; None
            without a baseline.
    """

    means: dict[str, float]
    original: NDArray[np.float64]
    attacked: NDArray[np.float64]
    against_baseline: tuple[NDArray[np.float64], NDArray[np.float64]] | None


def attacked_samples(e: Evaluation, base: Evaluation | None) -> AttackedSamples:
    """Pair each sample's attacked mean with its original value, and with the baseline's mean.

    Whole samples are the unit: each sample's attacked value is its mean over the variants, for
    the baseline and for this model alike.
    """
    off = e.values("offroad")
    means = attacked_means(e)
    orig_index = index_of(e.sample_id, e.original)
    common = [s for s in means if s in orig_index]
    return AttackedSamples(
        means=means,
        original=np.array([off[orig_index[s]] for s in common], dtype=np.float64),
        attacked=np.array([means[s] for s in common], dtype=np.float64),
        against_baseline=None if base is None else _paired(attacked_means(base), means),
    )


def attacked_pairs(
    base: Evaluation, e: Evaluation
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The attacked means of the samples both attacked: the baseline's and ``e``'s.

    In the baseline's order (:attr:`AttackedSamples.against_baseline`).
    """
    return _paired(attacked_means(base), attacked_means(e))


def _paired(
    base_means: dict[str, float], means: dict[str, float]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    paired = [s for s in base_means if s in means]
    return (
        np.array([base_means[s] for s in paired], dtype=np.float64),
        np.array([means[s] for s in paired], dtype=np.float64),
    )
