"""Wayformer, early fusion with a Perceiver-style latent encoder, from the paper's description.

Nayakanti et al., "Wayformer: Motion Forecasting via Simple & Efficient Attention Networks",
2022.

Tokens: every history step of the target and of every other agent is one token (per-step agent
MLP plus a sinusoidal time encoding); every map polyline is one token (point MLP with a masked
max-pool). A learned modality embedding (target history / other agents / map) is added and all
tokens form one set (early fusion). Encoder: ``num_latents`` learned latent queries cross-attend
to the token set, then ``encoder_layers`` self-attention layers run over the latents. Decoder:
``M`` learned mode queries, ``decoder_layers`` layers of self-attention over the modes,
cross-attention to the latents and a feed-forward layer. Each mode query is decoded into ``T``
per-step Gaussians (axis-aligned by default, ``correlation`` zero) and one logit.

Loss (:meth:`Wayformer.loss`): ``nll_weight * NLL(nearest mode) + ce_weight * CE(logits,
nearest mode) [+ ade_weight * ADE(nearest mode)]``, the nearest mode chosen by ADE over the
valid future steps (no gradient through the choice).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ontrack.data.batch import AgentBatch
from ontrack.models.base import ModelOutput, TrajectoryModel
from ontrack.models.features import (
    AGENT_FEATURE_DIM,
    POLYLINE_FEATURE_DIM,
    FeatureScales,
    agent_features,
    polyline_features,
)
from ontrack.models.gmm import GaussianHead, average_displacement, bivariate_nll
from ontrack.models.layers import (
    AttentionBlock,
    FeedForward,
    PolylineEncoder,
    TransformerLayer,
    sinusoidal_encoding,
)

_TARGET, _OTHERS, _MAP = 0, 1, 2


class Wayformer(TrajectoryModel):
    """Wayformer with early fusion and latent-query attention.

    Sizes default to the paper's baseline (d_model 256, 192 latents, 2 encoder and 8 decoder
    layers, 4 heads, FF 1024).

    Args:
        num_modes: ``M``.
        future_steps: ``T``.
        d_model: token width.
        num_heads: attention heads.
        d_ff: feed-forward hidden width.
        num_latents: learned latent queries of the encoder.
        encoder_layers: latent self-attention layers after the cross-attention.
        decoder_layers: decoder layers.
        dropout: dropout rate of the residual branches and feed-forward layers.
        attention_dropout: dropout on the attention weights; 0 by default because any other
            value disables PyTorch's fused attention kernel (several times slower on CPU).
        map_hidden: hidden width of the per-point polyline MLP (it runs on every map point, so
            it dominates memory at the papers' input sizes; VectorNet uses 64).
        predict_correlation: predict ``rho`` (default: zeros, axis-aligned Gaussians).
        position_scale: metres per unit of the raw mean output.
        min_scale: lower bound on the predicted sigmas, metres.
        nll_weight: weight of the NLL of the nearest mode.
        ce_weight: weight of the mode classification cross-entropy.
        ade_weight: weight of the ADE of the nearest mode (0 in the paper's objective).
        feature_scales: input normalisation constants.
    """

    def __init__(
        self,
        num_modes: int = 6,
        future_steps: int = 60,
        d_model: int = 256,
        num_heads: int = 4,
        d_ff: int = 1024,
        num_latents: int = 192,
        encoder_layers: int = 2,
        decoder_layers: int = 8,
        dropout: float = 0.1,
        attention_dropout: float = 0.0,
        map_hidden: int = 64,
        predict_correlation: bool = False,
        position_scale: float = 10.0,
        min_scale: float = 0.01,
        nll_weight: float = 1.0,
        ce_weight: float = 1.0,
        ade_weight: float = 0.0,
        feature_scales: FeatureScales | None = None,
    ) -> None:
        super().__init__(num_modes, future_steps)
        self.d_model = d_model
        self.feature_scales = feature_scales or FeatureScales()
        self.weights = {"nll": nll_weight, "ce": ce_weight, "ade": ade_weight}
        self.agent_embed = nn.Sequential(
            nn.Linear(AGENT_FEATURE_DIM, d_model), nn.ReLU(), nn.Linear(d_model, d_model)
        )
        self.map_encoder = PolylineEncoder(POLYLINE_FEATURE_DIM, d_model, hidden=map_hidden)
        self.modality = nn.Embedding(3, d_model)
        self.latents = nn.Parameter(torch.randn(num_latents, d_model) * d_model**-0.5)
        self.latent_cross = AttentionBlock(
            d_model, num_heads, dropout, cross=True, attention_dropout=attention_dropout
        )
        self.latent_cross_ff = FeedForward(d_model, d_ff, dropout)
        self.encoder = nn.ModuleList(
            TransformerLayer(d_model, num_heads, d_ff, dropout, attention_dropout=attention_dropout)
            for _ in range(encoder_layers)
        )
        self.latent_norm = nn.LayerNorm(d_model)
        self.mode_queries = nn.Parameter(torch.randn(num_modes, d_model) * d_model**-0.5)
        self.decoder = nn.ModuleList(
            TransformerLayer(
                d_model,
                num_heads,
                d_ff,
                dropout,
                num_memories=1,
                attention_dropout=attention_dropout,
            )
            for _ in range(decoder_layers)
        )
        self.output_norm = nn.LayerNorm(d_model)
        self.head = GaussianHead(
            d_model,
            steps_per_token=future_steps,
            hidden=d_model,
            predict_correlation=predict_correlation,
            position_scale=position_scale,
            min_scale=min_scale,
        )
        # No bias: a shift common to all modes leaves the softmax unchanged (it gets no gradient).
        self.logit_head = nn.Linear(d_model, 1, bias=False)

    def tokens(self, batch: AgentBatch) -> tuple[Tensor, Tensor]:
        """The early-fusion token set.

        Args:
            batch: the input batch.

        Returns:
            ``tokens (B, H + (N - 1) * H + L, D)`` (target history, other agents' histories,
            map polylines) and their validity ``(B, H + (N - 1) * H + L)``.
        """
        feats, valid = agent_features(batch, self.feature_scales)
        b, n, h, _ = feats.shape
        x = self.agent_embed(feats)
        x = x + sinusoidal_encoding(h, self.d_model, dtype=x.dtype, device=x.device)
        kind = torch.full((n,), _OTHERS, device=x.device, dtype=torch.long)
        kind[0] = _TARGET
        x = x + self.modality(kind)[None, :, None, :]
        poly, poly_valid = polyline_features(batch, self.feature_scales)
        map_tokens, map_valid = self.map_encoder(poly, poly_valid)
        map_tokens = map_tokens + self.modality.weight[_MAP]
        tokens = torch.cat([x.reshape(b, n * h, self.d_model), map_tokens], dim=1)
        token_valid = torch.cat([valid.reshape(b, n * h), map_valid], dim=1)
        return tokens, token_valid

    def forward(self, batch: AgentBatch) -> ModelOutput:
        """Predict ``M`` modes.

        Args:
            batch: the input batch (agent frame).

        Returns:
            The :class:`ModelOutput` with ``T = future_steps``; ``correlation`` is zero unless
            ``predict_correlation``.
        """
        tokens, token_valid = self.tokens(batch)
        b = tokens.shape[0]
        latents = self.latents.expand(b, -1, -1)
        latents = self.latent_cross_ff(self.latent_cross(latents, token_valid, tokens))
        for layer in self.encoder:
            latents = layer(latents)
        latents = self.latent_norm(latents)
        q = self.mode_queries.expand(b, -1, -1)
        for layer in self.decoder:
            q = layer(q, None, ((latents, None),))
        q = self.output_norm(q)
        mu, sigma, rho = self.head(q)
        logits = self.logit_head(q).squeeze(-1)
        return ModelOutput(
            trajectories=mu,
            scale=sigma,
            correlation=rho,
            logits=logits,
            probabilities=logits.softmax(dim=-1),
        )

    def loss(self, output: ModelOutput, batch: AgentBatch) -> tuple[Tensor, dict[str, Tensor]]:
        """Nearest-mode NLL plus mode cross-entropy (see the module docstring).

        The NLL is averaged over the valid future steps (nats per step), then over the samples
        that have at least one valid step; so are the cross-entropy and the ADE (metres).

        Args:
            output: prediction for ``batch``.
            batch: the batch with ``future (B, T, 2)`` and ``future_valid (B, T)``.

        Returns:
            ``(loss, parts)`` with parts ``nll``, ``ce``, ``ade`` (unweighted, detached) and
            ``loss``.
        """
        self._check_future(batch)
        future, valid = batch.future, batch.future_valid
        has = valid.any(-1).to(future.dtype)
        nsamples = has.sum().clamp_min(1.0)
        ade_all = average_displacement(output.trajectories, future, valid)  # (B, M)
        best = ade_all.detach().argmin(dim=-1)
        index = best[:, None, None, None].expand(-1, 1, self.future_steps, 2)
        mean = output.trajectories.gather(1, index).squeeze(1)
        scale = output.scale.gather(1, index).squeeze(1)
        corr = output.correlation.gather(1, index[..., 0]).squeeze(1)
        w = valid.to(future.dtype)
        step_nll = bivariate_nll(mean, scale, corr, future)  # (B, T)
        nll = ((step_nll * w).sum(-1) / w.sum(-1).clamp_min(1.0) * has).sum() / nsamples
        ce = (F.cross_entropy(output.logits, best, reduction="none") * has).sum() / nsamples
        ade = (ade_all.gather(1, best[:, None]).squeeze(1) * has).sum() / nsamples
        total = self.weights["nll"] * nll + self.weights["ce"] * ce + self.weights["ade"] * ade
        parts = {"nll": nll.detach(), "ce": ce.detach(), "ade": ade.detach()}
        parts["loss"] = total.detach()
        return total, parts


__all__ = ["Wayformer"]
