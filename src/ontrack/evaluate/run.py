"""Evaluate a prediction file or a checkpoint on a data source into an evaluation directory.

:func:`evaluate_predictions` scores predictions made elsewhere (world frame; see
:mod:`ontrack.formats.predictions.reading`) and needs only the base install;
:func:`evaluate_checkpoint` runs a checkpoint of ``ontrack train`` through Lightning's predict
loop (``ontrack[train]``), so ``devices`` / ``num_nodes`` / ``strategy`` spread it over
processes like training. Both write :data:`~ontrack.formats.evaluation.files.PER_SAMPLE_FILE` and
:data:`~ontrack.formats.evaluation.files.SUMMARY_FILE` (the checkpoint also
:data:`~ontrack.formats.evaluation.files.PREDICTIONS_FILE`) into a new directory, and return the
summary.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ontrack.data.batch import AgentBatch
    from ontrack.data.cache import ReaderOptions, SourceFormat
    from ontrack.data.samples import SampleConfig
    from ontrack.data.sources import LoadedSamples
    from ontrack.scoring.scores import Variant

__all__ = ["evaluate_checkpoint", "evaluate_predictions"]


def _source_counts(loaded: LoadedSamples) -> dict[str, Any]:
    return {
        "samples": len(loaded.samples),
        "skipped": dict(sorted(loaded.skipped.items())),
        "listing_skipped": loaded.listing_skipped,
        "map_undefined": dict(sorted(loaded.map_undefined.items())),
    }


def evaluate_predictions(
    predictions: str | os.PathLike[str],
    data: str,
    out: str | os.PathLike[str],
    *,
    limit: int | None = None,
    name: str | None = None,
    strict: bool = False,
    batch_size: int = 64,
    sample_config: SampleConfig | None = None,
    format: SourceFormat = "auto",
    options: ReaderOptions | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """Score a prediction file (world frame) against the samples of ``data``.

    Args:
        predictions: an Argoverse 2 submission ``.parquet`` or a nuScenes ``.json``.
        data: the source the predictions are for (a path, a prepared cache directory or
            ``"synthetic:N[:SEED]"``), read by :func:`ontrack.data.sources.load_samples`.
        out: a new (or empty) evaluation directory.
        limit: score only the first ``limit`` samples of the source.
        name: the evaluation's name (default: the directory's name).
        strict: any malformed or unmatched row, sample or probability sum is an error.
        batch_size: samples scored together.
        sample_config: sample settings of a raw source (the defaults when None; a prepared
            cache uses its own). The metrics depend only on the future length and the map
            crop, not on the model-input settings.
        format: force the source's format.
        options: reader options.
        progress: show a progress bar over batches.

    Returns:
        The summary (also written to ``out/summary.json``).

    Raises:
        FileNotFoundError: for a missing file or source.
        PredictionFileError: for an unreadable file, missing columns or fields, and with
            ``strict`` any problem; the message names the file, row or key and field.
        OutputExistsError: if ``out`` already holds something.
    """
    import numpy as np
    import torch
    from tqdm import tqdm

    from ontrack.data.cache import read_manifest
    from ontrack.data.samples import SampleConfig, collate_samples, to_agent
    from ontrack.data.sources import is_cache_dir, load_samples
    from ontrack.formats.predictions.reading import ProblemLog, match_predictions, read_predictions
    from ontrack.io import claim_output_dir
    from ontrack.scoring.scores import (
        SCORE_DTYPE,
        MetricOptions,
        build_summary,
        per_sample_schema,
        rows_table,
        score_batch,
        write_evaluation,
    )

    start = time.perf_counter()
    if not Path(predictions).is_file():
        raise FileNotFoundError(f"{predictions}: prediction file not found")
    with claim_output_dir(out) as out_dir:
        config = None if is_cache_dir(data) else sample_config  # a cache has its own settings
        # The file needs only the future length: it is checked (schema, types, keys, values)
        # before the source is read, so that a bad file fails in seconds.
        horizon = (
            SampleConfig(**read_manifest(data)["sample_config"])
            if config is None and is_cache_dir(data)
            else config or SampleConfig()
        ).future_steps
        problems = ProblemLog(strict=strict)
        pfile = read_predictions(predictions, horizon, problems)
        loaded = load_samples(data, config, format=format, options=options, limit=limit)
        samples = loaded.samples
        matched = match_predictions(
            pfile,
            [(s.scenario_id, s.track_id, s.sample_id) for s in samples],
            problems,
            origins=np.array([s.origin for s in samples], dtype=np.float64).reshape(-1, 2),
        )
        order = sorted(matched)
        metric_options = MetricOptions()
        rows: list[dict[str, Any]] = []
        chunks = range(0, len(order), batch_size)
        for lo in tqdm(chunks, desc="scoring", unit="batch", disable=not progress):
            idx = order[lo : lo + batch_size]
            batch = collate_samples([samples[i] for i in idx], dtype=SCORE_DTYPE)
            entries = [matched[i] for i in idx]
            m = max(len(e.probabilities) for e in entries)
            t = pfile.steps
            world = torch.zeros((len(idx), m, t, 2), dtype=torch.float64)
            prob = torch.zeros((len(idx), m), dtype=torch.float64)
            modes = torch.zeros((len(idx), m), dtype=torch.bool)
            for j, e in enumerate(entries):
                k = len(e.probabilities)
                world[j, :k] = torch.tensor(e.trajectories)
                prob[j, :k] = torch.tensor(e.probabilities)
                modes[j, :k] = True
            pred = to_agent(world, batch.origin, batch.yaw)
            rows.append(score_batch(batch, pred, prob, modes, options=metric_options))
        per_sample = rows_table(rows, per_sample_schema())
        mode_counts = Counter(len(matched[i].probabilities) for i in order)
        counts = {
            **_source_counts(loaded),
            "predictions": pfile.keys,
            "prediction_rows": pfile.rows,
            "predictions_matched": len(order),
            "rows": per_sample.num_rows,
            "samples_without_prediction": problems.count("samples_without_prediction"),
            "predictions_without_sample": problems.count("predictions_without_sample"),
            "malformed": problems.count("malformed"),
            "normalised_probabilities": problems.normalised,
            "mode_counts": {str(k): v for k, v in sorted(mode_counts.items())},
            "not_in_split": {},
        }
        settings = {
            "data": str(data),
            "checkpoint": None,
            "predictions": str(predictions),
            "predictions_format": pfile.format,
            "prediction_steps": pfile.steps,
            "sample_config": loaded.config.to_dict(),
            "run_config": None,
            "model": None,
            "batch_size": batch_size,
            "device": "cpu",
            "devices": 1,
            "limit": limit,
            "strict": strict,
            "metric_options": metric_options.to_dict(),
            "split": {"side": "all"},
        }
        summary = build_summary(
            name or out_dir.name,
            per_sample,
            counts,
            settings,
            start,
            problems.examples,
        )
        write_evaluation(out_dir, per_sample, summary)
        return summary


def evaluate_checkpoint(
    checkpoint: str | os.PathLike[str],
    data: str,
    out: str | os.PathLike[str],
    *,
    batch_size: int = 64,
    device: str = "cpu",
    limit: int | None = None,
    name: str | None = None,
    strict: bool = False,
    devices: int | str = 1,
    num_nodes: int = 1,
    strategy: str = "auto",
    num_workers: int = 0,
    format: SourceFormat = "auto",
    options: ReaderOptions | None = None,
    progress: bool = False,
    variants: Callable[[AgentBatch], list[Variant]] | None = None,
    attack: str | Sequence[tuple[str, float]] | None = None,
    speed_correction: bool = False,
    split: str = "all",
    sample_settings: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """Run a checkpoint of ``ontrack train`` over ``data`` and score it.

    The samples are cut with the checkpoint's own sample settings (its training config's
    ``data.sample``, future length from the model); a prepared cache must have been cut with
    the same future length. Prediction runs through Lightning's predict loop: with
    ``devices`` > 1 (or ``num_nodes`` > 1) each process scores a disjoint, unpadded share of
    the samples and writes its own rows; the process of global rank 0 merges them into the
    source's order and writes the directory.

    Args:
        checkpoint: a ``.ckpt`` written by ``ontrack train`` / ``ontrack finetune``.
        data: a path, a prepared cache directory or ``"synthetic:N[:SEED]"``.
        out: a new (or empty) evaluation directory.
        batch_size: samples per batch and process.
        device: Lightning accelerator (``"cpu"``, ``"gpu"``/``"cuda"``, ``"auto"``).
        limit: evaluate only the first ``limit`` samples.
        name: the evaluation's name (default: the directory's name).
        strict: probabilities that do not sum to 1 are an error (a checkpoint has no other
            kind of unmatched or malformed row).
        devices: processes per node (Lightning ``devices``).
        num_nodes: nodes (Lightning ``num_nodes``).
        strategy: Lightning strategy (``"auto"``, ``"ddp"``, ``"ddp_spawn"``, ...).
        num_workers: DataLoader workers per process.
        format: force the source's format.
        options: reader options.
        progress: show Lightning's progress bar over batches.
        variants: batch -> the :class:`~ontrack.scoring.scores.Variant` to predict and
            score (the scene attack's warped copies next to the original); the original only
            when None. Give ``attack`` instead for the scene attack.
        attack: scene-attack variants evaluated next to the original scenes in the same pass
            over the data: ``"all"`` (the paper's 18 Table II variants), a spec such as
            ``"smooth_turn:2,ripple_road:-1"`` (:func:`ontrack.attack.parse_variants`) or
            ``(kind, power)`` pairs. Each variant adds one row per sample (its
            ``attack_kind`` / ``attack_power``), its predictions go to
            attacked_predictions.parquet and the summary gains the ``attack`` object (per
            variant, per kind, overall, worst-case SOR / HOR; see
            :mod:`ontrack.formats.evaluation.files`).
        speed_correction: slow each attacked target's history down to the feasibility limit
            of its variant (``ontrack.attack.attack_batch``); the rows concerned are counted
            in ``counts["speed_corrected"]``. Needs ``attack``.
        split: ``"all"`` scores every sample of ``data``; ``"train"``, ``"val"`` or
            ``"test"`` only those on that side of the checkpoint's training split (the
            fractions and seed of its saved configuration, the fallback's moves of its saved
            data-module state: see :func:`ontrack.data.split.select_split`); the others
            are counted in ``counts["not_in_split"]`` by side.
        sample_settings: sample settings given for this evaluation (``--future-steps``
            ...): each must equal the checkpoint's, which cut its samples; a prepared cache
            must have been prepared with the checkpoint's settings (a ``ValueError`` names the
            differing field otherwise).

    Returns:
        The summary (on the rank-0 process; other ranks of a ``ddp`` launch return ``{}``).

    Raises:
        ImportError: without the ``train`` extra (lightning), with the install command.
        ValueError: for a bad ``attack`` spec, ``attack`` together with ``variants``, or
            ``speed_correction`` without ``attack``; for a ``split`` side that holds no
            sample of ``data`` (naming the source and the run's fractions).
        FileNotFoundError: for a missing checkpoint or source.
        OutputExistsError: if ``out`` already holds something.
    """
    try:
        import lightning  # noqa: F401
    except ImportError as exc:  # pragma: no cover - the base install
        raise ImportError(
            'evaluating a checkpoint needs Lightning: pip install "ontrack[train]" '
            "(scoring a predictions file does not)"
        ) from exc
    from ontrack.attack import parse_variants
    from ontrack.evaluate.checkpoint import run_checkpoint

    chosen: Sequence[tuple[str, float]] = (
        parse_variants(attack) if attack is None or isinstance(attack, str) else attack
    )
    return run_checkpoint(
        checkpoint,
        data,
        out,
        batch_size=batch_size,
        device=device,
        limit=limit,
        name=name,
        strict=strict,
        devices=devices,
        num_nodes=num_nodes,
        strategy=strategy,
        num_workers=num_workers,
        format=format,
        options=options,
        progress=progress,
        variants=variants,
        attack=chosen,
        speed_correction=speed_correction,
        split=split,
        sample_settings=sample_settings,
    )
