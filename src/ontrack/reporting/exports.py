"""Evaluations of an attack export joined to the evaluation of their original source.

``ontrack evaluate`` of a directory written by ``ontrack attack export`` gives attacked rows
only, keyed by the original sample ids (:mod:`ontrack.evaluate.exported`); Table II needs them
next to the same model's rows on the original scenes. :func:`join_attack_exports` joins every
such *export evaluation* (attacked rows and no original row) to the nearest evaluation listed
before it that has original rows: ``ontrack report evals/orig evals/export`` reports one model,
``ontrack report evals/a evals/a-export evals/b evals/b-export`` two. The joined evaluation
keeps the original's name, its rows first, then the export's, so the report pairs each sample's
original value with the mean of its attacked variants (whole original samples resampled) as for
an ``evaluate --attack`` evaluation.

Refused (``ValueError`` naming the directories): an export evaluation with no evaluation of
original scenes before it, one joined to an evaluation that already holds attacked rows, an
export holding a sample that the original evaluation did not score, rows of two exports with
the same key, and exports attacked under different protocols.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ontrack.formats.evaluation.reading import Evaluation

__all__ = ["is_export_evaluation", "join_attack_exports"]


def is_export_evaluation(e: Evaluation) -> bool:
    """True for an evaluation whose every row is attacked (an attack export's)."""
    return len(e) > 0 and not bool(e.original.any())


def join_attack_exports(evaluations: Sequence[Evaluation]) -> tuple[list[Evaluation], list[str]]:
    """The evaluations with every export evaluation joined to its original (module docs).

    Returns:
        The evaluations to report (an export evaluation no longer on its own) and the notes
        the report shows (original samples that no export attacked).

    Raises:
        ValueError: for the cases of the module docs.
    """
    groups: list[tuple[Evaluation, list[Evaluation]]] = []
    for e in evaluations:
        if not is_export_evaluation(e):
            groups.append((e, []))
            continue
        if not groups:
            raise ValueError(
                f"{e.path}: an evaluation of an attack export (attacked rows only) must follow "
                "the evaluation of its original source (`ontrack report ORIGINAL EXPORT`)"
            )
        groups[-1][1].append(e)
    out: list[Evaluation] = []
    notes: list[str] = []
    for original, exports in groups:
        if not exports:
            out.append(original)
            continue
        joined, note = _join(original, exports)
        out.append(joined)
        notes.extend(note)
    return out, notes


def _protocol(original: Evaluation, exports: Sequence[Evaluation]) -> str:
    found = {e.attack_protocol for e in exports}
    if len(found) > 1:
        detail = "; ".join(f"{e.path}: {e.attack_protocol}" for e in exports)
        raise ValueError(
            f"{original.path}: its attack exports were attacked under different protocols "
            f"({detail}); their Table II values measure different things: report each on its own"
        )
    return str(found.pop())


def _check_pairs(original: Evaluation, export: Evaluation) -> None:
    if original.has_attacks:
        raise ValueError(
            f"{export.path}: an attack export's evaluation follows {original.path}, which holds "
            "attacked rows itself (`evaluate --attack`); put the evaluation of the original "
            "scenes alone before it"
        )
    scored = set(original.sample_id[original.original].tolist())
    unpaired = sorted(set(export.sample_id.tolist()) - scored)
    if unpaired:
        raise ValueError(
            f"{export.path}: {len(unpaired)} attacked samples are not among the samples "
            f"{original.path} scored (first: {unpaired[0]!r}); evaluate the original source "
            "the export was made from, with the same samples, before it"
        )


def _join(original: Evaluation, exports: Sequence[Evaluation]) -> tuple[Evaluation, list[str]]:
    """One evaluation of the original rows and every export's attacked rows."""
    for export in exports:
        _check_pairs(original, export)
    protocol = _protocol(original, exports)
    parts = [original, *exports]
    keys = np.concatenate([e.keys for e in parts])
    unique, counts = np.unique(keys, return_counts=True)
    if len(unique) != len(keys):
        raise ValueError(
            f"{original.path}: its attack exports ({', '.join(str(e.path) for e in exports)}) "
            f"score the same variant of a sample twice (key {unique[counts > 1][0]!r})"
        )
    names = list(dict.fromkeys(m for e in parts for m in e.metrics))
    attacked = set(np.concatenate([e.sample_id for e in exports]).tolist())
    left = int(sum(s not in attacked for s in original.sample_id))
    notes = (
        [
            f"{original.name}: {left} of its samples are in no attack export (Table II pairs "
            "the rest)"
        ]
        if left
        else []
    )
    summary = original.summary
    if summary is not None:
        variants = tuple(dict.fromkeys(v for e in exports for v in (e.settings.attack or ())))
        settings = replace(summary.settings, attack=variants, attack_protocol=protocol)
        summary = replace(summary, settings=settings)
    joined = Evaluation(
        path=original.path,
        name=original.name,
        summary=summary,
        keys=keys,
        sample_id=np.concatenate([e.sample_id for e in parts]),
        attack_kind=np.concatenate([e.attack_kind for e in parts]),
        attack_power=np.concatenate([e.attack_power for e in parts]),
        metrics={m: np.concatenate([e.values(m) for e in parts]) for m in names},
    )
    return joined, notes
