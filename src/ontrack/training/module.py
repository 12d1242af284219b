"""A LightningModule that adds the paper's auxiliary losses to any trajectory model's own loss.

The objective of every training step is

    ``L = w_orig * L_model + alpha * (w_off * L_off + w_dir * L_dir - w_div * L_div)``

with ``L_model = model.loss(output, batch)`` and the three auxiliary terms evaluated by
:class:`~ontrack.losses.AuxiliaryLoss` on **all** predicted modes (none are masked: the ground
truth's validity says nothing about where a prediction may go), against the batch's drivable
area, centrelines and current positions, for the targets the map terms describe
(:data:`~ontrack.data.batch.MAP_TARGET_TYPES`: a pedestrian target adds no auxiliary term,
and its map metrics are left out). The auxiliary terms run in float32 with autocast off,
so mixed precision never reaches the geometry.

Metrics: every metric of :data:`ontrack.metrics.METRICS` (the paper's six and the rates) on
validation, and a cheap subset (``train_metrics``) on training, through
:class:`~ontrack.metrics.TrajectoryMetrics` (sum / count states, so values are exact under DDP;
the validation losses are sample-weighted means through ``MeanMetric``, exact too);
``miss_rate`` and ``brier_min_fde`` use the model's mode probabilities. On batches whose samples
carry synthetic manoeuvre endpoints, :class:`~ontrack.training.coverage.ManeuverCoverage` is
logged too. Everything is logged under ``train/`` and ``val/``.

Optimisers (:class:`~ontrack.training.settings.OptimSettings`): AutoBots' Adam with the learning
rate halved at given epochs and Wayformer's AdamW with a one-cycle schedule are the model
presets; gradient clipping is the Trainer's (``gradient_clip_val``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict
from typing import Any

import lightning as L
import torch
from torch import Tensor, nn
from torchmetrics.aggregation import MeanMetric

from ontrack.data.batch import AgentBatch
from ontrack.losses.auxiliary import AuxiliaryLoss, AuxiliaryLossOutput
from ontrack.metrics import DEFAULT_MISS_THRESHOLD_M, METRICS, MetricConfig, TrajectoryMetrics
from ontrack.models.base import ModelOutput, TrajectoryModel
from ontrack.training.checkpoint_model import ADDED_HPARAMS, load_model_weights
from ontrack.training.coverage import DEFAULT_COVERAGE_THRESHOLD, ManeuverCoverage
from ontrack.training.settings import AuxSettings, OptimSettings

__all__ = ["TrajectoryLightningModule", "load_model_weights"]

#: Validation metrics (all of :data:`ontrack.metrics.METRICS`).
VAL_METRICS: tuple[str, ...] = tuple(METRICS)


class TrajectoryLightningModule(L.LightningModule):
    """Train any :class:`~ontrack.models.TrajectoryModel` with the auxiliary losses.

    Args:
        model: the model.
        aux: auxiliary objective (type, weights, margins); none by default.
        optim: optimiser and schedule; AutoBots' by default.
        miss_threshold: miss-rate radius, metres.
        coverage_threshold: manoeuvre-coverage radius, metres.
        train_metrics: metrics updated on every training step.
        config: the run configuration (plain containers), saved as the checkpoint's
            hyper-parameters so a checkpoint says how it was trained.
    """

    def __init__(
        self,
        model: TrajectoryModel,
        aux: AuxSettings | None = None,
        optim: OptimSettings | None = None,
        *,
        miss_threshold: float = DEFAULT_MISS_THRESHOLD_M,
        coverage_threshold: float = DEFAULT_COVERAGE_THRESHOLD,
        train_metrics: Sequence[str] = ("min_ade", "min_fde", "miss_rate"),
        config: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.model = model
        self.aux_settings = aux or AuxSettings()
        self.optim_settings = optim or OptimSettings()
        a = self.aux_settings
        self.aux_loss = AuxiliaryLoss(
            a.weights,
            margins=a.margins,
            max_diversity_distance=a.max_diversity_distance,
            diversity_gate=a.diversity_gate,
        )
        # The metrics use the objective's margins (one MapLossConfig).
        self.metric_config = MetricConfig(a.margins, miss_threshold)
        options = self.metric_config.options()
        self.train_metrics = TrajectoryMetrics(tuple(train_metrics), **options)
        self.val_metrics = TrajectoryMetrics(VAL_METRICS, **options)
        self.val_coverage = ManeuverCoverage(coverage_threshold)
        self.val_means = nn.ModuleDict()  # sample-weighted means of the logged losses
        #: Metrics of the latest validation run (set at the end of each validation epoch).
        self.last_validation: dict[str, float] = {}
        hparams: dict[str, Any] = dict(config) if config is not None else {}
        hparams.setdefault(ADDED_HPARAMS[0], plain_config(asdict(self.aux_settings)))
        hparams.setdefault(ADDED_HPARAMS[1], plain_config(asdict(self.optim_settings)))
        self.save_hyperparameters(hparams)

    # ------------------------------------------------------------------------------ forward

    def forward(self, batch: AgentBatch) -> ModelOutput:
        """The model's prediction for ``batch``."""
        return self.model(batch)

    def objective(
        self, batch: AgentBatch, output: ModelOutput
    ) -> tuple[Tensor, AuxiliaryLossOutput, dict[str, Tensor]]:
        """The training objective of one batch.

        Returns:
            ``(total, auxiliary terms, model loss parts)``; ``total`` is the weighted sum.
        """
        original, parts = self.model.loss(output, batch)
        w = self.aux_settings.weights
        needs_area = w.offroad > 0 or w.diversity > 0
        device_type = output.trajectories.device.type
        map_target = batch.map_target_mask()
        with torch.autocast(device_type=device_type, enabled=False):
            pred = output.trajectories.float()
            aux = self.aux_loss(
                pred,
                area=batch.area.to(dtype=torch.float32) if needs_area else None,
                centerlines=batch.centerlines.to(dtype=torch.float32) if w.direction > 0 else None,
                start=batch.start.float(),
                valid=None if map_target is None else map_target.view(-1, 1, 1),
                original_loss=original.float(),
            )
        parts = {f"model_{k}": v for k, v in parts.items() if k != "loss"}
        parts["model_loss"] = original.detach()
        return aux.total, aux, parts

    def training_step(self, batch: AgentBatch, batch_idx: int) -> Tensor:
        """One optimisation step's loss; logs it, its parts and the training metrics."""
        output = self.model(batch)
        total, aux, parts = self.objective(batch, output)
        bs = batch.batch_size
        self.log("train/loss", total.detach(), prog_bar=True, batch_size=bs)
        self._log_parts("train", aux, parts, bs)
        with torch.autocast(device_type=output.trajectories.device.type, enabled=False):
            self.train_metrics.update(**self._metric_inputs(batch, output))
        return total

    def on_train_epoch_end(self) -> None:
        """Log the training metrics accumulated over the epoch."""
        for name, value in self.train_metrics.compute().items():
            self.log(f"train/{name}", value.float(), sync_dist=False)
        self.train_metrics.reset()

    def validation_step(self, batch: AgentBatch, batch_idx: int) -> None:
        """Accumulate the validation metrics and loss of one batch."""
        output = self.model(batch)
        total, aux, parts = self.objective(batch, output)
        bs = batch.batch_size
        values = {"val/loss": total.detach().float(), **self._parts("val", aux, parts)}
        for name, value in values.items():
            self._log_mean(name, value, bs)
        with torch.autocast(device_type=output.trajectories.device.type, enabled=False):
            self.val_metrics.update(**self._metric_inputs(batch, output))
            self.val_coverage.update(output.trajectories, batch.extras)

    def on_validation_epoch_end(self) -> None:
        """Log every validation metric (synchronised sums across processes)."""
        self.last_validation = self.validation_results()
        for name, value in self.last_validation.items():
            self.log(f"val/{name}", value, sync_dist=False)
        self.val_metrics.reset()
        self.val_coverage.reset()

    def validation_results(self) -> dict[str, float]:
        """Current validation metrics (and coverage, when synthetic endpoints were seen)."""
        results = {k: float(v) for k, v in self.val_metrics.compute().items()}
        coverage = self.val_coverage.compute()  # every process calls it: it synchronises
        if float(coverage.pop("maneuvers")) > 0:
            results.update({k: float(v) for k, v in coverage.items()})
        return results

    # -------------------------------------------------------------------------------- helpers

    @staticmethod
    def _metric_inputs(batch: AgentBatch, output: ModelOutput) -> dict[str, Any]:
        return {
            "pred": output.trajectories.detach().float(),
            "gt": batch.future.float(),
            "prob": output.probabilities.detach().float(),
            "area": batch.area.to(dtype=torch.float32),
            "centerlines": batch.centerlines.to(dtype=torch.float32),
            "start": batch.start.float(),
            "gt_valid": batch.future_valid,
            "map_valid": batch.map_target_mask(),
        }

    def _parts(
        self, stage: str, aux: AuxiliaryLossOutput, parts: Mapping[str, Tensor]
    ) -> dict[str, Tensor]:
        w = self.aux_settings.weights
        values = {f"{stage}/{k}": v.detach().float() for k, v in parts.items()}
        for name in ("offroad", "direction", "diversity"):
            if getattr(w, name) > 0:
                values[f"{stage}/aux_{name}"] = getattr(aux, name).detach().float()
        return values

    def _log_parts(
        self, stage: str, aux: AuxiliaryLossOutput, parts: Mapping[str, Tensor], batch_size: int
    ) -> None:
        self.log_dict(self._parts(stage, aux, parts), batch_size=batch_size)

    def _log_mean(self, name: str, value: Tensor, weight: int) -> None:
        """Log a sample-weighted epoch mean through a MeanMetric (exact under DDP)."""
        key = name.replace("/", "__")
        if key not in self.val_means:  # the same keys on every process: model and weights fix them
            self.val_means[key] = MeanMetric().to(self.device)
        metric = self.val_means[key]
        assert isinstance(metric, MeanMetric)
        metric.update(value, weight)
        self.log(name, metric, on_step=False, on_epoch=True, metric_attribute=f"val_means.{key}")

    # ----------------------------------------------------------------------------- optimiser

    def configure_optimizers(self) -> Any:
        """The configured optimiser and learning-rate schedule."""
        o = self.optim_settings
        params = [p for p in self.model.parameters() if p.requires_grad]
        optimizer: torch.optim.Optimizer
        if o.name == "adam":
            optimizer = torch.optim.Adam(params, lr=o.lr, weight_decay=o.weight_decay)
        else:
            optimizer = torch.optim.AdamW(params, lr=o.lr, weight_decay=o.weight_decay)
        if o.schedule == "constant":
            return optimizer
        scheduler: torch.optim.lr_scheduler.LRScheduler
        interval = o.interval
        if o.schedule == "multistep":
            scheduler = torch.optim.lr_scheduler.MultiStepLR(
                optimizer, milestones=list(o.milestones), gamma=o.gamma
            )
        else:
            total = int(self.trainer.estimated_stepping_batches)
            scheduler = torch.optim.lr_scheduler.OneCycleLR(
                optimizer, max_lr=o.lr, total_steps=max(total, 1), pct_start=o.pct_start
            )
            interval = "step"
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": interval, "frequency": 1},
        }


def plain_config(value: Any) -> Any:
    """Tuples as lists: settings as configuration values (YAML, JSON, hyper-parameters)."""
    if isinstance(value, dict):
        return {k: plain_config(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain_config(v) for v in value]
    return value
