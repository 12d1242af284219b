"""``summary.json`` of an evaluation directory as typed records: one writer, one reader.

:class:`Summary` is the file (the layout is :mod:`ontrack.formats.evaluation.files`'s):
``ontrack evaluate`` builds one and :meth:`Summary.write` writes it; reports, plots and studies
read it with :meth:`Summary.read`, which checks every field once and names the file and the key
of anything that is not as expected (:class:`EvaluationFormatError`). Reading a file and writing
it again gives the same bytes: values keep their JSON types (an integer stays one), JSON's
``null`` for a number reads as NaN and NaN writes as ``null``, and the keys that only some
evaluations have (``settings.num_nodes`` and ``settings.strategy``, ``timing.predict_seconds``
and ``attack``: checkpoint evaluations; the split details: ``--split`` of one side) are read
as None when absent and left out when None.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ontrack.formats.evaluation._fields import (
    ABSENT,
    EvaluationFormatError,
    JsonObject,
    interval_dicts,
    is_int,
    is_number,
    read_interval,
)
from ontrack.formats.evaluation.attack_summary import AttackSummary
from ontrack.formats.evaluation.files import ATTACK_SUMMARY_KEY
from ontrack.formats.intervals import Interval

__all__ = [
    "Counts",
    "EvaluationFormatError",
    "Settings",
    "Split",
    "SplitDetail",
    "Summary",
    "Timing",
]


@dataclass(frozen=True)
class Counts:
    """``summary["counts"]``: what was scored and what was not (the keys of ``COUNT_KEYS``).

    Attributes:
        samples: samples of the data source that were loaded (and chosen by ``--split``).
        predictions: prediction keys in the file, or samples a checkpoint predicted.
        prediction_rows: rows (JSON entries) read, or a checkpoint's rows (one per mode).
        predictions_matched: samples scored.
        rows: rows of per_sample.parquet.
        samples_without_prediction: reason -> samples.
        predictions_without_sample: reason -> predictions.
        malformed: reason -> rows or entries left out.
        normalised_probabilities: predictions whose probabilities were rescaled to sum 1.
        mode_counts: modes (as a string) -> predictions.
        skipped: reason -> candidates of the source that did not become samples.
        listing_skipped: ``(source, reason, path)`` of each file that was not read.
        map_undefined: reason -> samples whose map metrics are undefined.
        speed_corrected: attacked rows whose target was slowed down.
        not_in_split: side -> samples left out by ``--split``.
    """

    samples: int
    predictions: int
    prediction_rows: int
    predictions_matched: int
    rows: int
    samples_without_prediction: Mapping[str, int]
    predictions_without_sample: Mapping[str, int]
    malformed: Mapping[str, int]
    normalised_probabilities: int
    mode_counts: Mapping[str, int]
    skipped: Mapping[str, int]
    listing_skipped: tuple[tuple[str, ...], ...]
    map_undefined: Mapping[str, int]
    speed_corrected: int
    not_in_split: Mapping[str, int]

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file."""
        return {
            "speed_corrected": self.speed_corrected,
            "samples": self.samples,
            "skipped": dict(self.skipped),
            "listing_skipped": [list(s) for s in self.listing_skipped],
            "map_undefined": dict(self.map_undefined),
            "predictions": self.predictions,
            "prediction_rows": self.prediction_rows,
            "predictions_matched": self.predictions_matched,
            "rows": self.rows,
            "samples_without_prediction": dict(self.samples_without_prediction),
            "predictions_without_sample": dict(self.predictions_without_sample),
            "malformed": dict(self.malformed),
            "normalised_probabilities": self.normalised_probabilities,
            "mode_counts": dict(self.mode_counts),
            "not_in_split": dict(self.not_in_split),
        }

    @classmethod
    def _read(cls, block: JsonObject) -> Counts:
        def counts(name: str) -> dict[str, int]:
            return block.mapping(name, is_int, "integers")

        listing = block.checked(
            "listing_skipped",
            lambda v: (
                isinstance(v, list)
                and all(isinstance(s, list) and all(isinstance(x, str) for x in s) for s in v)
            ),
            "a list of [source, reason, path] lists",
        )
        return cls(
            samples=block.integer("samples"),
            predictions=block.integer("predictions"),
            prediction_rows=block.integer("prediction_rows"),
            predictions_matched=block.integer("predictions_matched"),
            rows=block.integer("rows"),
            samples_without_prediction=counts("samples_without_prediction"),
            predictions_without_sample=counts("predictions_without_sample"),
            malformed=counts("malformed"),
            normalised_probabilities=block.integer("normalised_probabilities"),
            mode_counts=counts("mode_counts"),
            skipped=counts("skipped"),
            listing_skipped=tuple(tuple(s) for s in listing),
            map_undefined=counts("map_undefined"),
            speed_corrected=block.integer("speed_corrected"),
            not_in_split=counts("not_in_split"),
        )


@dataclass(frozen=True)
class SplitDetail:
    """The training run's split behind ``--split train|val|test`` (``settings.split``).

    Attributes:
        val_fraction: the run's ``data.val_fraction``.
        test_fraction: the run's ``data.test_fraction``.
        split_seed: the run's ``data.split_seed``.
        by: ``"recording"`` or ``"window"``.
        recordings: side -> recordings among the evaluated ones.
        samples: side -> samples among the evaluated ones.
        moved: recording -> the side the fallback moved it to.
        note: what the split had to do differently (None when nothing).
    """

    val_fraction: float
    test_fraction: float
    split_seed: int
    by: str
    recordings: Mapping[str, int]
    samples: Mapping[str, int]
    moved: Mapping[str, str]
    note: str | None


@dataclass(frozen=True)
class Split:
    """``settings.split``: the side of the training run's split that was scored.

    Attributes:
        side: ``"all"``, ``"train"``, ``"val"`` or ``"test"``.
        detail: the run's split (None for ``"all"``).
    """

    side: str
    detail: SplitDetail | None = None

    def to_dict(self) -> dict[str, Any]:
        """``{"side": ...}`` and, with a detail, its fields next to it."""
        d = self.detail
        if d is None:
            return {"side": self.side}
        return {
            "side": self.side,
            "val_fraction": d.val_fraction,
            "test_fraction": d.test_fraction,
            "split_seed": d.split_seed,
            "by": d.by,
            "recordings": dict(d.recordings),
            "samples": dict(d.samples),
            "moved": dict(d.moved),
            "note": d.note,
        }

    @classmethod
    def _read(cls, block: JsonObject) -> Split:
        side = block.text("side")
        if len(block.value) == 1:  # no side chosen: the run's split was not looked at
            return cls(side)
        detail = SplitDetail(
            val_fraction=block.number("val_fraction"),
            test_fraction=block.number("test_fraction"),
            split_seed=block.integer("split_seed"),
            by=block.text("by"),
            recordings=block.mapping("recordings", is_int, "integers"),
            samples=block.mapping("samples", is_int, "integers"),
            moved=block.mapping("moved", lambda v: isinstance(v, str), "strings"),
            note=block.optional_text("note"),
        )
        return cls(side, detail)


@dataclass(frozen=True)
class Settings:
    """``summary["settings"]``: what produced the results (the keys of ``SETTINGS_KEYS``).

    Attributes:
        data: the ``--data`` string.
        checkpoint: the evaluated checkpoint (None for a predictions file).
        predictions: the scored predictions file (None for a checkpoint).
        predictions_format: ``"av2-parquet"``, ``"nuscenes-json"`` or None.
        prediction_steps: points per trajectory that were scored.
        sample_config: ``SampleConfig.to_dict()`` of the samples.
        run_config: the checkpoint's training configuration (None for a predictions file).
        model: the model's name (None for a predictions file).
        batch_size: samples per batch.
        device: the accelerator.
        devices: processes per node.
        limit: only the first ``limit`` samples (None: all).
        strict: problems were errors.
        metric_options: margins and thresholds of the metrics.
        attack: the scene-attack variants as ``"KIND:POWER"`` labels (None without).
        speed_correction: attacked targets were slowed down.
        attack_protocol: what the attack warped (``ontrack.attack.AttackProtocol``'s value);
            written with ``attack`` only (None otherwise; an older file without it was
            ``"faithful"``).
        split: the side of the training split that was scored.
        ontrack_version: the version that wrote the file.
        num_nodes: nodes (checkpoints only; None otherwise, and not written).
        strategy: the Lightning strategy (checkpoints only; None otherwise, and not written).
    """

    data: str
    checkpoint: str | None
    predictions: str | None
    predictions_format: str | None
    prediction_steps: int
    sample_config: Mapping[str, Any]
    run_config: Mapping[str, Any] | None
    model: str | None
    batch_size: int
    device: str
    devices: int | str
    limit: int | None
    strict: bool
    metric_options: Mapping[str, float]
    attack: tuple[str, ...] | None
    speed_correction: bool
    split: Split
    ontrack_version: str
    num_nodes: int | None = None
    strategy: str | None = None
    attack_protocol: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file."""
        protocol = {} if self.attack_protocol is None else {"attack_protocol": self.attack_protocol}
        launch: dict[str, Any] = {} if self.num_nodes is None else {"num_nodes": self.num_nodes}
        if self.strategy is not None:
            launch["strategy"] = self.strategy
        return {
            "attack": None if self.attack is None else list(self.attack),
            "speed_correction": self.speed_correction,
            **protocol,
            "data": self.data,
            "checkpoint": self.checkpoint,
            "predictions": self.predictions,
            "predictions_format": self.predictions_format,
            "prediction_steps": self.prediction_steps,
            "sample_config": dict(self.sample_config),
            "run_config": None if self.run_config is None else dict(self.run_config),
            "model": self.model,
            "batch_size": self.batch_size,
            "device": self.device,
            "devices": self.devices,
            **launch,
            "limit": self.limit,
            "strict": self.strict,
            "metric_options": dict(self.metric_options),
            "split": self.split.to_dict(),
            "ontrack_version": self.ontrack_version,
        }

    @classmethod
    def _read(cls, block: JsonObject) -> Settings:
        run_config = block.checked("run_config", lambda v: v is None or isinstance(v, dict),
                                   "an object or null")  # fmt: skip
        attack = block.raw("attack")
        names = ("num_nodes", "strategy", "attack_protocol")
        optional = {name: block.raw(name, optional=True) for name in names}
        if optional["num_nodes"] is not ABSENT and not is_int(optional["num_nodes"]):
            raise block.error("num_nodes", "an integer", optional["num_nodes"])
        for name in ("strategy", "attack_protocol"):
            if optional[name] is not ABSENT and not isinstance(optional[name], str):
                raise block.error(name, "a string", optional[name])
        return cls(
            data=block.text("data"),
            checkpoint=block.optional_text("checkpoint"),
            predictions=block.optional_text("predictions"),
            predictions_format=block.optional_text("predictions_format"),
            prediction_steps=block.integer("prediction_steps"),
            sample_config=block.mapping("sample_config", lambda v: True, "settings"),
            run_config=run_config,
            model=block.optional_text("model"),
            batch_size=block.integer("batch_size"),
            device=block.text("device"),
            devices=block.checked(
                "devices", lambda v: is_int(v) or isinstance(v, str), "an integer or a string"
            ),
            limit=block.checked("limit", lambda v: v is None or is_int(v), "an integer or null"),
            strict=block.flag("strict"),
            metric_options=block.mapping("metric_options", is_number, "numbers"),
            attack=None if attack is None else block.strings("attack"),
            speed_correction=block.flag("speed_correction"),
            split=Split._read(block.child("split")),
            ontrack_version=block.text("ontrack_version"),
            **{k: v for k, v in optional.items() if v is not ABSENT},
        )


@dataclass(frozen=True)
class Timing:
    """``summary["timing"]``.

    Attributes:
        seconds: the whole evaluation (loading the samples included, writing excluded).
        samples_per_second: scored samples over ``seconds`` (None when ``seconds`` is 0).
        predict_seconds: the predict loop alone (checkpoints only; None otherwise, not written).
    """

    seconds: float
    samples_per_second: float | None
    predict_seconds: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file."""
        out: dict[str, Any] = {
            "seconds": self.seconds,
            "samples_per_second": self.samples_per_second,
        }
        if self.predict_seconds is not None:
            out["predict_seconds"] = self.predict_seconds
        return out

    @classmethod
    def _read(cls, block: JsonObject) -> Timing:
        predict = block.raw("predict_seconds", optional=True)
        return cls(
            seconds=block.number("seconds"),
            samples_per_second=block.optional_number("samples_per_second"),
            predict_seconds=None if predict is ABSENT else block.number("predict_seconds"),
        )


@dataclass(frozen=True)
class Summary:
    """An evaluation's ``summary.json`` (see :mod:`ontrack.formats.evaluation.files`).

    Attributes:
        name: the evaluation's name.
        metrics: metric -> bootstrap mean and interval over the rows without attack.
        counts: what was scored and what was not.
        settings: what produced the results.
        timing: how long it took.
        problems: the first messages of what ``counts`` counts as not scored.
        attack: the scene-attack results (None without ``--attack``; not written then).
    """

    name: str
    metrics: Mapping[str, Interval]
    counts: Counts
    settings: Settings
    timing: Timing
    problems: tuple[str, ...]
    attack: AttackSummary | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the file (NaN where a metric has no value)."""
        out: dict[str, Any] = {
            "name": self.name,
            "metrics": interval_dicts(self.metrics),
            "counts": self.counts.to_dict(),
            "settings": self.settings.to_dict(),
            "timing": self.timing.to_dict(),
            "problems": list(self.problems),
        }
        if self.attack is not None:
            out[ATTACK_SUMMARY_KEY] = self.attack.to_dict()
        return out

    def write(self, path: str | os.PathLike[str]) -> None:
        """Write the file atomically (indented JSON, sorted keys, NaN as ``null``)."""
        from ontrack.io import atomic_write_json

        atomic_write_json(path, self.to_dict())

    @classmethod
    def read(cls, path: str | os.PathLike[str]) -> Summary:
        """Read and check a ``summary.json``.

        Raises:
            EvaluationFormatError: for a missing or unreadable file, invalid JSON, or a field
                that is missing or not of its type (naming the file and the dotted key).
        """
        file = Path(path)
        if not file.is_file():
            raise EvaluationFormatError(
                f"{file}: missing (expected the summary written by `ontrack evaluate`)"
            )
        try:
            value = json.loads(file.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise EvaluationFormatError(f"{file}: not valid JSON ({exc})") from exc
        return cls.from_dict(value, str(file))

    @classmethod
    def from_dict(cls, value: Any, source: str = "summary") -> Summary:
        """The record of a JSON object in the file's form (``source`` names it in errors)."""
        block = JsonObject(value, source)
        attack = block.raw(ATTACK_SUMMARY_KEY, optional=True)
        problems = block.strings("problems")
        return cls(
            name=block.text("name"),
            metrics=block.each("metrics", read_interval),
            counts=Counts._read(block.child("counts")),
            settings=Settings._read(block.child("settings")),
            timing=Timing._read(block.child("timing")),
            problems=problems,
            attack=None if attack is ABSENT else AttackSummary.from_dict(attack, source),
        )
