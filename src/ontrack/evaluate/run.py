"""Evaluate a prediction file or a checkpoint on a data source into an evaluation directory.

:func:`evaluate_predictions` scores predictions made elsewhere (world frame; see
:mod:`ontrack.formats.predictions.reading`) and needs only the base install;
:func:`evaluate_checkpoint` runs a checkpoint of ``ontrack train`` through Lightning's predict
loop (``ontrack[train]``), so the options' ``devices`` / ``num_nodes`` / ``strategy`` spread it
over processes like training. Both take an :class:`~ontrack.evaluate.options.EvaluationOptions`,
write :data:`~ontrack.formats.evaluation.files.PER_SAMPLE_FILE`,
:data:`~ontrack.formats.evaluation.files.SUMMARY_FILE` and
:data:`~ontrack.formats.evaluation.files.PREDICTIONS_FILE` (the predictions scored: the
checkpoint's, or the file's in their canonical mode order) into a new directory, and return the
:class:`~ontrack.formats.evaluation.summary.Summary`.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import pyarrow as pa

from ontrack.evaluate.directory import build_summary, ontrack_version, plain_config, write_directory
from ontrack.evaluate.exported import (
    AttackExport,
    ExportAttack,
    attack_export_of,
    label_export_rows,
)
from ontrack.evaluate.options import EvaluationOptions
from ontrack.formats.evaluation.files import NO_ATTACK, SAMPLE_ID_COLUMN, variant_label
from ontrack.formats.evaluation.summary import Counts, Settings, Split, Summary

if TYPE_CHECKING:
    from ontrack.data.samples import AgentSample, SampleConfig
    from ontrack.data.sources import LoadedSamples
    from ontrack.evaluate.checkpoint import PredictedRows
    from ontrack.evaluate.samples import ChosenSamples
    from ontrack.formats.predictions.reading import PredictionEntry, PredictionFile, ProblemLog
    from ontrack.training.checkpoint_model import Checkpoint

__all__ = ["evaluate_checkpoint", "evaluate_predictions"]

_DEFAULTS = EvaluationOptions()


def _source_counts(loaded: LoadedSamples) -> dict[str, Any]:
    """The counts of what the source did not give as samples."""
    return {
        "skipped": dict(sorted(loaded.skipped.items())),
        "listing_skipped": tuple(tuple(s) for s in loaded.listing_skipped),
        "map_undefined": dict(sorted(loaded.map_undefined.items())),
    }


def evaluate_predictions(
    predictions: str | os.PathLike[str],
    data: str,
    out: str | os.PathLike[str],
    options: EvaluationOptions = _DEFAULTS,
) -> Summary:
    """Score a prediction file (world frame) against the samples of ``data``.

    The file is checked (schema, types, keys, values) before the source is read, so that a bad
    file fails in seconds; it needs only the samples' future length. When ``data`` is a
    directory written by ``ontrack attack export`` (its manifest next to the scenes) the
    predictions are keyed by export ids and every row is labelled as the attacked variant of
    its original sample (:func:`~ontrack.evaluate.exported.label_export_rows`): the summary
    records the variants and the protocol as an ``--attack`` evaluation does.

    Args:
        predictions: an Argoverse 2 submission ``.parquet`` or a nuScenes ``.json``.
        data: the source the predictions are for (a path, a prepared cache directory or
            ``"synthetic:N[:SEED]"``), read by :func:`ontrack.data.sources.load_samples`.
        out: a new (or empty) evaluation directory.
        options: the evaluation's options; ``sample_settings`` cut the samples of a raw source
            (a prepared cache uses its own; the metrics depend only on the future length and
            the map crop, not on the model-input settings); the device options do not apply.

    Returns:
        The summary (also written to ``out/summary.json``).

    Raises:
        ValueError: for ``split``, ``attack`` or ``speed_correction`` in ``options``.
        ManifestError: (a ``ValueError``) an export whose manifest lacks a scored sample or
            mixes protocols.
        FileNotFoundError: for a missing file or source.
        PredictionFileError: for an unreadable file, missing columns or fields, and with
            ``strict`` any problem; the message names the file, row or key and field.
        OutputExistsError: if ``out`` already holds something.
    """
    import numpy as np

    from ontrack.data.sources import load_samples
    from ontrack.formats.predictions.reading import ProblemLog, match_predictions, read_predictions
    from ontrack.io import claim_output_dir

    options.refuse_checkpoint_options()
    start = time.perf_counter()
    if not Path(predictions).is_file():
        raise FileNotFoundError(f"{predictions}: prediction file not found")
    export = attack_export_of(data)
    with claim_output_dir(out) as out_dir:
        config, horizon = _prediction_samples_config(data, options)
        problems = ProblemLog(strict=options.strict)
        pfile = read_predictions(predictions, horizon, problems)
        loaded = load_samples(
            data,
            config,
            format=options.source_format,
            options=options.reader_options,
            limit=options.limit,
        )
        samples = loaded.samples
        matched = match_predictions(
            pfile,
            [(s.scenario_id, s.track_id, s.sample_id) for s in samples],
            problems,
            origins=np.array([s.origin for s in samples], dtype=np.float64).reshape(-1, 2),
        )
        per_sample, scored = _score_matched(samples, pfile, matched, options)
        per_sample, attack = _label_if_export(per_sample, export)
        counts = _prediction_counts(loaded, pfile, matched, problems, per_sample.num_rows)
        if attack is not None:
            counts = replace(counts, speed_corrected=attack.speed_corrected)
        settings = _prediction_settings(str(predictions), data, pfile, loaded, options, attack)
        name = options.name or out_dir.name
        summary = build_summary(
            name, per_sample, counts, settings, start, problems=problems.examples
        )
        write_directory(out_dir, per_sample, summary, predictions=scored)
        return summary


def _label_if_export(
    per_sample: pa.Table, export: AttackExport | None
) -> tuple[pa.Table, ExportAttack | None]:
    """The rows as attacked variants of their original samples when the data is an export."""
    if export is None:
        return per_sample, None
    return label_export_rows(per_sample, export)


def _prediction_samples_config(
    data: str, options: EvaluationOptions
) -> tuple[SampleConfig | None, int]:
    """The sample settings of a raw source (None for a cache: its own) and the horizon."""
    from ontrack.data.cache import read_manifest
    from ontrack.data.samples import SampleConfig
    from ontrack.data.sources import is_cache_dir

    if is_cache_dir(data):
        return None, SampleConfig(**read_manifest(data)["sample_config"]).future_steps
    config = SampleConfig(**options.sample_settings)
    return config, config.future_steps


def _score_matched(
    samples: Sequence[AgentSample],
    pfile: PredictionFile,
    matched: Mapping[int, PredictionEntry],
    options: EvaluationOptions,
) -> tuple[pa.Table, pa.Table]:
    """per_sample.parquet's rows of the matched samples, in the source's order, by batches.

    Returns:
        ``(per_sample, predictions)``: the scores, and the scored predictions as
        predictions.parquet holds a checkpoint's (world frame, the modes in the order the
        per-mode columns follow, keyed by the samples' ids), so that ``ontrack plot`` draws
        them.
    """
    import torch

    from ontrack.data.samples import collate_samples, to_agent
    from ontrack.formats.predictions.av2 import Av2Submission
    from ontrack.progress import track
    from ontrack.scoring.scores import (
        SCORE_DTYPE,
        per_sample_schema,
        predictions_schema,
        rows_table,
        score_batch,
    )

    order = sorted(matched)
    rows: list[dict[str, Any]] = []
    predicted: list[dict[str, Any]] = []
    chunks = range(0, len(order), options.batch_size)
    show = None if options.progress else False
    for lo in track(chunks, "scoring", unit="batch", show=show):
        idx = order[lo : lo + options.batch_size]
        batch = collate_samples([samples[i] for i in idx], dtype=SCORE_DTYPE)
        entries = [matched[i] for i in idx]
        m = max(len(e.probabilities) for e in entries)
        world = torch.zeros((len(idx), m, pfile.steps, 2), dtype=torch.float64)
        prob = torch.zeros((len(idx), m), dtype=torch.float64)
        modes = torch.zeros((len(idx), m), dtype=torch.bool)
        for j, e in enumerate(entries):
            k = len(e.probabilities)
            world[j, :k] = torch.tensor(e.trajectories)
            prob[j, :k] = torch.tensor(e.probabilities)
            modes[j, :k] = True
        pred = to_agent(world, batch.origin, batch.yaw)
        rows.append(score_batch(batch, pred, prob, modes, options=options.metric_options))
        keys = {
            "scenario_id": batch.scenario_id,
            "track_id": batch.track_id,
            SAMPLE_ID_COLUMN: batch.sample_id,
        }
        predicted.append(Av2Submission.columns(world.numpy(), prob.numpy(), modes.numpy(), keys))
    return rows_table(rows, per_sample_schema()), rows_table(predicted, predictions_schema())


def _prediction_counts(
    loaded: LoadedSamples,
    pfile: PredictionFile,
    matched: Mapping[int, PredictionEntry],
    problems: ProblemLog,
    rows: int,
) -> Counts:
    mode_counts = Counter(len(e.probabilities) for e in matched.values())
    return Counts(
        samples=len(loaded.samples),
        predictions=pfile.keys,
        prediction_rows=pfile.rows,
        predictions_matched=len(matched),
        rows=rows,
        samples_without_prediction=problems.count("samples_without_prediction"),
        predictions_without_sample=problems.count("predictions_without_sample"),
        malformed=problems.count("malformed"),
        normalised_probabilities=problems.normalised,
        mode_counts={str(k): v for k, v in sorted(mode_counts.items())},
        speed_corrected=0,
        not_in_split={},
        **_source_counts(loaded),
    )


def _prediction_settings(
    predictions: str,
    data: str,
    pfile: PredictionFile,
    loaded: LoadedSamples,
    options: EvaluationOptions,
    attack: ExportAttack | None,
) -> Settings:
    return Settings(
        data=str(data),
        checkpoint=None,
        predictions=predictions,
        predictions_format=pfile.format,
        prediction_steps=pfile.steps,
        sample_config=loaded.config.to_dict(),
        run_config=None,
        model=None,
        batch_size=options.batch_size,
        device="cpu",
        devices=1,
        limit=options.limit,
        strict=options.strict,
        metric_options=options.metric_options.to_dict(),
        attack=None if attack is None else attack.variants,
        speed_correction=False,
        attack_protocol=None if attack is None else attack.protocol,
        split=Split("all"),
        ontrack_version=ontrack_version(),
    )


def evaluate_checkpoint(
    checkpoint: str | os.PathLike[str] | Checkpoint,
    data: str,
    out: str | os.PathLike[str],
    options: EvaluationOptions = _DEFAULTS,
    *,
    loaded: LoadedSamples | None = None,
) -> Summary | None:
    """Run a checkpoint of ``ontrack train`` over ``data`` and score it.

    The samples are cut with the checkpoint's own sample settings; settings given in
    ``options.sample_settings`` must equal them and a prepared cache must have been cut with
    them. Prediction runs through Lightning's predict loop: with ``devices`` > 1 (or
    ``num_nodes`` > 1) each process scores a disjoint, unpadded share of the samples and
    writes its own rows; the process of global rank 0 merges them into the source's order and
    writes the directory. With ``options.attack`` every variant adds one row per sample (its
    ``attack_kind`` / ``attack_power``), its predictions go to attacked_predictions.parquet and
    the summary gains its ``attack`` object (see :mod:`ontrack.formats.evaluation.files`).
    With ``options.split`` other than ``"all"`` only the samples on that side of the
    checkpoint's training split are scored (its saved fractions, seed and fallback moves: see
    :func:`ontrack.data.split.select_split`); the others are counted in
    ``counts.not_in_split`` by side. An attack export as ``data`` gives attacked rows as for
    :func:`evaluate_predictions` (predictions.parquet keeps the export ids: it is a prediction
    file for the same export).

    Args:
        checkpoint: a ``.ckpt`` written by ``ontrack train`` / ``ontrack finetune``, or one
            already loaded.
        data: a path, a prepared cache directory or ``"synthetic:N[:SEED]"``.
        out: a new (or empty) evaluation directory.
        options: the evaluation's options.
        loaded: the samples of ``data`` already loaded with the checkpoint's sample settings
            (a benchmark comparing loops over the same samples reads them once); then only
            ``options.limit`` applies to them (their first ``limit``).

    Returns:
        The summary on the process of global rank 0; None on the other processes of a DDP
        launch.

    Raises:
        ImportError: without the ``train`` extra (lightning), with the install command.
        ValueError: for sample settings other than the checkpoint's, a ``split`` side that
            holds no sample of ``data`` (naming the source and the run's fractions), or
            ``options.attack`` with an attack export.
        ManifestError: (a ``ValueError``) an export whose manifest lacks a scored sample or
            mixes protocols.
        FileNotFoundError: for a missing checkpoint or source.
        OutputExistsError: if ``out`` already holds something.
    """
    _require_lightning()
    from ontrack.evaluate.checkpoint import predict_rows
    from ontrack.evaluate.samples import load_checkpoint_samples, select_run_split
    from ontrack.training.checkpoint_model import Checkpoint

    start = time.perf_counter()
    export = _export_to_score(data, options)
    with ExitStack() as claim:
        out_dir = _claim_as_rank(claim, out)
        trained = checkpoint if isinstance(checkpoint, Checkpoint) else Checkpoint.load(checkpoint)
        loaded = load_checkpoint_samples(trained, data, options, loaded)
        chosen = select_run_split(
            trained, loaded.samples, options.split, str(data), by_time=not _is_cache(data)
        )
        rows = predict_rows(trained.model, chosen.samples, out_dir, options)
        if rows is None:  # another process of a DDP launch: rank 0 writes
            return None
        counts = _checkpoint_counts(loaded, chosen, rows)
        per_sample, attack = _label_if_export(rows.per_sample, export)
        settings = _checkpoint_settings(trained, data, loaded, chosen.split, options)
        if attack is not None:
            counts = replace(counts, speed_corrected=attack.speed_corrected)
            settings = replace(settings, attack=attack.variants, attack_protocol=attack.protocol)
        name = options.name or out_dir.name
        summary = build_summary(
            name, per_sample, counts, settings, start, predict_seconds=rows.seconds
        )
        write_directory(out_dir, per_sample, summary, rows.predictions, rows.attacked)
        return summary


def _export_to_score(data: str, options: EvaluationOptions) -> AttackExport | None:
    """The attack export ``data`` is (None for another source); refuses attacking it again."""
    export = attack_export_of(data)
    if export is not None and options.attack:
        raise ValueError(
            f"{data}: an attack export (its scenes are already attacked, see "
            f"{export.manifest.name}); leave --attack out"
        )
    return export


def _require_lightning() -> None:
    try:
        import lightning  # noqa: F401
    except ImportError as exc:  # pragma: no cover - the base install
        raise ImportError(
            'evaluating a checkpoint needs Lightning: pip install "ontrack[train]" '
            "(scoring a predictions file does not)"
        ) from exc


def _claim_as_rank(claim: ExitStack, out: str | os.PathLike[str]) -> Path:
    """The output directory: claimed by the process of global rank 0, only made by others."""
    from ontrack.evaluate.checkpoint import global_rank
    from ontrack.io import claim_output_dir

    if global_rank() == 0:
        return claim.enter_context(claim_output_dir(out))
    out_dir = Path(out)  # a process launched by DDP: rank 0 claimed the directory
    out_dir.mkdir(parents=True, exist_ok=True)
    return out_dir


def _is_cache(data: str) -> bool:
    from ontrack.data.sources import is_cache_dir

    return is_cache_dir(data)


def _checkpoint_counts(loaded: LoadedSamples, chosen: ChosenSamples, rows: PredictedRows) -> Counts:
    kinds = rows.per_sample.column("attack_kind").to_pylist()
    return Counts(
        samples=len(chosen.samples),
        predictions=len(chosen.samples),
        prediction_rows=rows.predictions.num_rows,
        predictions_matched=sum(k == NO_ATTACK for k in kinds),
        rows=rows.per_sample.num_rows,
        samples_without_prediction={},
        predictions_without_sample={},
        malformed={},
        normalised_probabilities=rows.normalised_probabilities,
        mode_counts=rows.mode_counts,
        speed_corrected=rows.speed_corrected,
        not_in_split=chosen.not_in_split,
        **_source_counts(loaded),
    )


def _checkpoint_settings(
    checkpoint: Checkpoint,
    data: str,
    loaded: LoadedSamples,
    split: Split,
    options: EvaluationOptions,
) -> Settings:
    attack = tuple(variant_label(k, p) for k, p in options.attack)
    return Settings(
        data=str(data),
        checkpoint=checkpoint.source,
        predictions=None,
        predictions_format=None,
        prediction_steps=checkpoint.model.future_steps,
        sample_config=loaded.config.to_dict(),
        run_config=plain_config(checkpoint.hyper_parameters),
        model=checkpoint.model_name,
        batch_size=options.batch_size,
        device=options.device,
        devices=options.devices,
        num_nodes=options.num_nodes,
        strategy=options.strategy,
        limit=options.limit,
        strict=options.strict,
        metric_options=options.metric_options.to_dict(),
        attack=attack or None,
        speed_correction=options.speed_correction,
        attack_protocol=str(options.attack_protocol) if attack else None,
        split=split,
        ontrack_version=ontrack_version(),
    )
