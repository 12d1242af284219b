"""The samples a checkpoint is evaluated on: cut with its own settings, one side of its split.

A checkpoint's samples are cut with the sample settings it was trained with
(:attr:`~ontrack.training.checkpoint_model.Checkpoint.sample`): settings given for the
evaluation must be the same, and so must a prepared cache's (:func:`check_sample_settings`).
``--split`` keeps the samples on one side of the run's own training split
(:func:`select_run_split`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from ontrack.data.samples import AgentSample, SampleConfig
from ontrack.formats.evaluation.summary import Split, SplitDetail

if TYPE_CHECKING:
    from ontrack.data.sources import LoadedSamples
    from ontrack.evaluate.options import EvaluationOptions
    from ontrack.training.checkpoint_model import Checkpoint

__all__ = ["ChosenSamples", "check_sample_settings", "load_checkpoint_samples", "select_run_split"]


def check_sample_settings(checkpoint: Checkpoint, data: str, given: Mapping[str, Any]) -> None:
    """Refuse sample settings other than the checkpoint's, before any sample is read.

    A setting given for the evaluation (``--future-steps`` ...) must have the checkpoint's
    value, and a prepared cache (``data``) must have been prepared with the checkpoint's
    settings (its manifest's ``sample_config``); otherwise the same model would give other
    numbers without a word.

    Raises:
        ValueError: naming the checkpoint, the cache or the option, and each differing field
            with both values.
    """
    from ontrack.data.cache import read_manifest
    from ontrack.data.sources import is_cache_dir
    from ontrack.training.checkpoint_model import sample_differences

    trained = checkpoint.sample.to_dict()
    for key, value in given.items():
        if key not in trained:
            raise ValueError(f"{key}: not a sample setting (known: {', '.join(trained)})")
        if value != trained[key]:
            raise ValueError(
                f"--{key.replace('_', '-')} {value}: {checkpoint.source} was trained with "
                f"{key}={trained[key]}, and its samples are cut with its own settings (leave it "
                "out)"
            )
    if is_cache_dir(data):
        cached = SampleConfig(**read_manifest(data)["sample_config"])
        differences = sample_differences(checkpoint.sample, cached)
        if differences:
            raise ValueError(
                f"{data}: the cache was prepared with other sample settings than "
                f"{checkpoint.source} was trained with ({'; '.join(differences)}: checkpoint != "
                "cache); prepare a cache with the checkpoint's settings or evaluate the raw source"
            )


def load_checkpoint_samples(
    checkpoint: Checkpoint,
    data: str,
    options: EvaluationOptions,
    loaded: LoadedSamples | None = None,
) -> LoadedSamples:
    """The samples of ``data`` cut with the checkpoint's settings (checked first).

    Args:
        checkpoint: the evaluated checkpoint.
        data: the source (a raw source is cut with the checkpoint's settings, a prepared cache
            has its own, which must be the same).
        options: the evaluation's ``sample_settings``, ``limit``, source format and reader
            options.
        loaded: the samples of ``data`` already loaded with the checkpoint's settings (then
            only ``limit`` applies: their first ``limit``).

    Raises:
        ValueError: for settings other than the checkpoint's (:func:`check_sample_settings`),
            or samples whose horizon is not the model's.
    """
    from ontrack.data.sources import is_cache_dir, load_samples

    check_sample_settings(checkpoint, data, options.sample_settings)
    if loaded is None:
        loaded = load_samples(
            data,
            None if is_cache_dir(data) else checkpoint.sample,
            format=options.source_format,
            options=options.reader_options,
            limit=options.limit,
        )
    elif options.limit is not None:
        loaded = replace(loaded, samples=loaded.samples[: options.limit])
    steps = checkpoint.model.future_steps
    if loaded.config.future_steps != steps:
        raise ValueError(
            f"{data}: samples have {loaded.config.future_steps} future steps, the checkpoint's "
            f"model predicts {steps}"
        )
    return loaded


@dataclass(frozen=True)
class ChosenSamples:
    """The samples on one side of a training split, and what was left out.

    Attributes:
        samples: the chosen samples, in the source's order.
        split: what ``settings.split`` of the summary records.
        not_in_split: side -> samples left out (``counts.not_in_split``).
    """

    samples: list[AgentSample]
    split: Split
    not_in_split: dict[str, int] = field(default_factory=dict)


def select_run_split(
    checkpoint: Checkpoint,
    samples: Sequence[AgentSample],
    side: str,
    source: str,
    *,
    by_time: bool = True,
) -> ChosenSamples:
    """The samples on ``side`` of a checkpoint's training split (every sample for ``"all"``).

    The split is the training run's (:attr:`Checkpoint.split` with
    :func:`~ontrack.data.split.select_split`), so the user cannot give other fractions or
    another seed by mistake.

    Args:
        checkpoint: the evaluated checkpoint.
        samples: the samples of the evaluated source, in its order.
        side: ``"all"``, ``"train"``, ``"val"`` or ``"test"``.
        source: the source's name (for messages).
        by_time: order a window fallback by time (in-memory extraction) rather than by sample
            order (a prepared cache), as the data module does.

    Raises:
        EmptySplitError: (a ``ValueError``) when no sample is on ``side``, naming the source,
            the side and the run's fractions.
        ValueError: when the checkpoint holds no data configuration (no split to choose from).
    """
    from ontrack.data.split import SIDES, select_split

    if side == "all":
        return ChosenSamples(list(samples), Split("all"))
    run = checkpoint.split
    if run is None:
        raise ValueError(
            f"{checkpoint.source}: no data configuration in its hyper-parameters (no training "
            f"split to take the {side} side of)"
        )
    keys = [str(s.extras["split_key"]) for s in samples]
    order = [float(s.timestamp) for s in samples] if by_time else None
    chosen, whole, note = select_split(keys, side, run, order=order, source=source)
    detail = SplitDetail(
        val_fraction=run.val_fraction,
        test_fraction=run.test_fraction,
        split_seed=run.seed,
        by=whole.by,
        recordings={s: len({keys[i] for i in whole.side(s)}) for s in SIDES},
        samples={s: len(whole.side(s)) for s in SIDES},
        moved=whole.moved,
        note=note,
    )
    left_out = {s: len(whole.side(s)) for s in SIDES if s != side and whole.side(s)}
    return ChosenSamples([samples[i] for i in chosen], Split(side, detail), left_out)
