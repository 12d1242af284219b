"""AutoBots, ego variant, written from the paper's description.

Girgis et al., "Latent Variable Sequential Set Transformers for Joint Multi-Agent Motion
Prediction", ICLR 2022.

Encoder: each agent's history is embedded per step, a sinusoidal positional encoding over time
is added, and ``encoder_layers`` blocks alternate a *temporal* self-attention (over the history
steps of each agent) with a *social* self-attention (over the agents at each step). The target's
encoded history (which has absorbed the social context) is the decoder's context. Map polylines
are encoded by a point MLP with a masked max-pool.

Decoder: ``M`` learnable seed vectors, one per mode, repeated over the ``T`` future steps with a
positional encoding; ``decoder_layers`` blocks of temporal self-attention over the future
queries, cross-attention to the map tokens and cross-attention to the context, each followed by a
feed-forward layer. Each future query is decoded into a bivariate Gaussian
``(mu_x, mu_y, sigma_x, sigma_y, rho)``. A second set of ``M`` learnable seeds attends to the
context and the map and is scored into the mode logits (the prior ``p(z | X)``).

Loss (:meth:`AutoBotsEgo.loss`): the ELBO-style objective of the paper with the mode posterior
``q(z) = p(z | Y, X)`` computed without gradient,
``nll_weight * E_q[-log p(Y | z, X)] + kl_weight * KL(q || p(z | X))
+ entropy_weight * (-H(p(z | X))) + ade_weight * min_z ADE_z + fde_weight * FDE_{argmin ADE}``.
"""

from __future__ import annotations

import torch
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
from ontrack.models.gmm import (
    GaussianHead,
    average_displacement,
    bivariate_nll,
    final_displacement,
)
from ontrack.models.layers import (
    AttentionBlock,
    FeedForward,
    PolylineEncoder,
    TransformerLayer,
    sinusoidal_encoding,
)


class _DecoderBlock(nn.Module):
    """Temporal self-attention over future steps, cross-attention to map and context, FF."""

    def __init__(
        self, d_model: int, num_heads: int, d_ff: int, dropout: float, attention_dropout: float
    ) -> None:
        super().__init__()
        ad = attention_dropout
        self.temporal = AttentionBlock(d_model, num_heads, dropout, attention_dropout=ad)
        self.map_attention = AttentionBlock(
            d_model, num_heads, dropout, cross=True, attention_dropout=ad
        )
        self.context_attention = AttentionBlock(
            d_model, num_heads, dropout, cross=True, attention_dropout=ad
        )
        self.ff = FeedForward(d_model, d_ff, dropout)

    def forward(
        self,
        x: Tensor,
        context: Tensor,
        context_valid: Tensor,
        map_tokens: Tensor,
        map_valid: Tensor,
    ) -> Tensor:
        """``x (B, M, T, D)``; context ``(B, H, D)``; map ``(B, L, D)`` -> ``(B, M, T, D)``."""
        b, m, t, d = x.shape
        x = self.temporal(x)
        # Cross-attention treats queries independently: fold modes and steps into one axis so the
        # keys are projected once per sample rather than once per mode.
        flat = x.reshape(b, m * t, d)
        flat = self.map_attention(flat, map_valid, map_tokens)
        flat = self.context_attention(flat, context_valid, context)
        out: Tensor = self.ff(flat).reshape(b, m, t, d)
        return out


class AutoBotsEgo(TrajectoryModel):
    """AutoBots-Ego: predicts ``M`` modes of the target agent's future.

    Sizes default to the paper's (d_model 128, 2 + 2 blocks, 16 heads, FF 384, dropout 0.1).

    Args:
        num_modes: ``M``.
        future_steps: ``T``.
        d_model: token width.
        num_heads: attention heads.
        d_ff: feed-forward hidden width.
        encoder_layers: encoder blocks (each temporal + social attention).
        decoder_layers: decoder blocks.
        dropout: dropout rate of the residual branches and feed-forward layers.
        attention_dropout: dropout on the attention weights; 0 by default because any other
            value disables PyTorch's fused attention kernel (several times slower on CPU).
        map_hidden: hidden width of the per-point polyline MLP (it runs on every map point, so
            it dominates memory at the papers' input sizes; VectorNet uses 64).
        predict_correlation: predict ``rho`` (else zeros).
        position_scale: metres per unit of the raw mean output.
        min_scale: lower bound on the predicted sigmas, metres.
        nll_weight: weight of the posterior-weighted NLL.
        kl_weight: weight of ``KL(posterior || prior)`` over modes.
        entropy_weight: weight of the negative prior entropy (> 0 spreads the prior).
        ade_weight: weight of the best-of-M ADE term.
        fde_weight: weight of the FDE of the best-ADE mode.
        feature_scales: input normalisation constants.
    """

    def __init__(
        self,
        num_modes: int = 6,
        future_steps: int = 60,
        d_model: int = 128,
        num_heads: int = 16,
        d_ff: int = 384,
        encoder_layers: int = 2,
        decoder_layers: int = 2,
        dropout: float = 0.1,
        attention_dropout: float = 0.0,
        map_hidden: int = 64,
        predict_correlation: bool = True,
        position_scale: float = 10.0,
        min_scale: float = 0.01,
        nll_weight: float = 1.0,
        kl_weight: float = 1.0,
        entropy_weight: float = 0.0,
        ade_weight: float = 1.0,
        fde_weight: float = 0.0,
        feature_scales: FeatureScales | None = None,
    ) -> None:
        super().__init__(num_modes, future_steps)
        self.d_model = d_model
        self.feature_scales = feature_scales or FeatureScales()
        self.weights = {
            "nll": nll_weight,
            "kl": kl_weight,
            "entropy": entropy_weight,
            "ade": ade_weight,
            "fde": fde_weight,
        }
        self.agent_embed = nn.Sequential(
            nn.Linear(AGENT_FEATURE_DIM, d_model), nn.ReLU(), nn.Linear(d_model, d_model)
        )
        self.temporal_layers = nn.ModuleList(
            TransformerLayer(d_model, num_heads, d_ff, dropout, attention_dropout=attention_dropout)
            for _ in range(encoder_layers)
        )
        self.social_layers = nn.ModuleList(
            TransformerLayer(d_model, num_heads, d_ff, dropout, attention_dropout=attention_dropout)
            for _ in range(encoder_layers)
        )
        self.context_norm = nn.LayerNorm(d_model)
        self.map_encoder = PolylineEncoder(POLYLINE_FEATURE_DIM, d_model, hidden=map_hidden)
        self.mode_seeds = nn.Parameter(torch.randn(num_modes, d_model) * d_model**-0.5)
        self.decoder_layers = nn.ModuleList(
            _DecoderBlock(d_model, num_heads, d_ff, dropout, attention_dropout)
            for _ in range(decoder_layers)
        )
        self.output_norm = nn.LayerNorm(d_model)
        self.head = GaussianHead(
            d_model,
            predict_correlation=predict_correlation,
            position_scale=position_scale,
            min_scale=min_scale,
        )
        self.prob_seeds = nn.Parameter(torch.randn(num_modes, d_model) * d_model**-0.5)
        self.prob_layer = TransformerLayer(
            d_model,
            num_heads,
            d_ff,
            dropout,
            num_memories=2,
            self_attention=False,
            attention_dropout=attention_dropout,
        )
        # No bias on the score: softmax over modes is invariant to a shared shift.
        self.prob_head = nn.Sequential(nn.LayerNorm(d_model), nn.Linear(d_model, 1, bias=False))

    def encode(self, batch: AgentBatch) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Encode the scene.

        Args:
            batch: the input batch.

        Returns:
            ``context (B, H, D)`` (the target's encoded history), ``context_valid (B, H)``,
            ``map_tokens (B, L, D)`` and ``map_valid (B, L)``.
        """
        feats, valid = agent_features(batch, self.feature_scales)
        x = self.agent_embed(feats)
        steps = feats.shape[2]
        x = x + sinusoidal_encoding(steps, self.d_model, dtype=x.dtype, device=x.device)
        social_valid = valid.transpose(1, 2)
        for temporal, social in zip(self.temporal_layers, self.social_layers, strict=True):
            x = temporal(x, valid)  # (B, N, H, D): attention over H for each agent
            x = social(x.transpose(1, 2), social_valid).transpose(1, 2)  # over N at each step
        context = self.context_norm(x[:, 0])
        poly, poly_valid = polyline_features(batch, self.feature_scales)
        map_tokens, map_valid = self.map_encoder(poly, poly_valid)
        return context, valid[:, 0], map_tokens, map_valid

    def forward(self, batch: AgentBatch) -> ModelOutput:
        """Predict ``M`` modes.

        Args:
            batch: the input batch (agent frame).

        Returns:
            The :class:`ModelOutput` with ``T = future_steps``.
        """
        context, context_valid, map_tokens, map_valid = self.encode(batch)
        b, d = context.shape[0], self.d_model
        m, t = self.num_modes, self.future_steps
        pe = sinusoidal_encoding(t, d, dtype=context.dtype, device=context.device)
        x = (self.mode_seeds[:, None, :] + pe[None]).expand(b, m, t, d)
        for layer in self.decoder_layers:
            x = layer(x, context, context_valid, map_tokens, map_valid)
        mu, sigma, rho = self.head(self.output_norm(x))
        seeds = self.prob_seeds.expand(b, m, d)
        p = self.prob_layer(seeds, None, ((context, context_valid), (map_tokens, map_valid)))
        logits = self.prob_head(p).squeeze(-1)
        return ModelOutput(
            trajectories=mu.squeeze(-2),
            scale=sigma.squeeze(-2),
            correlation=rho.squeeze(-1),
            logits=logits,
            probabilities=logits.softmax(dim=-1),
        )

    def loss(self, output: ModelOutput, batch: AgentBatch) -> tuple[Tensor, dict[str, Tensor]]:
        """The AutoBots objective (see the module docstring).

        NLL terms are summed over the valid future steps and divided by their number (nats per
        step); displacement terms are in metres; every term is averaged over the batch. Samples
        without any valid future step contribute nothing.

        Args:
            output: prediction for ``batch``.
            batch: the batch with ``future (B, T, 2)`` and ``future_valid (B, T)``.

        Returns:
            ``(loss, parts)`` with parts ``nll``, ``kl``, ``entropy``, ``ade``, ``fde``
            (unweighted, detached) and ``loss``.
        """
        self._check_future(batch)
        future, valid = batch.future, batch.future_valid
        w = valid[:, None].to(future.dtype)  # (B, 1, T)
        count = w.sum(-1).clamp_min(1.0)  # (B, 1)
        has = valid.any(-1).to(future.dtype)  # (B,)
        nsamples = has.sum().clamp_min(1.0)
        step_nll = bivariate_nll(
            output.trajectories, output.scale, output.correlation, future[:, None]
        )
        seq_nll = (step_nll * w).sum(-1)  # (B, M), summed over valid steps
        log_prior = output.logits.log_softmax(dim=-1)
        with torch.no_grad():
            posterior = (log_prior - seq_nll).softmax(dim=-1)
        nll = ((posterior * seq_nll).sum(-1) / count[:, 0] * has).sum() / nsamples
        log_post = posterior.clamp_min(1e-12).log()
        kl = ((posterior * (log_post - log_prior)).sum(-1) * has).sum() / nsamples
        prior = log_prior.exp()
        neg_entropy = ((prior * log_prior).sum(-1) * has).sum() / nsamples
        ade_all = average_displacement(output.trajectories, future, valid)
        ade, best = ade_all.min(dim=-1)
        ade = (ade * has).sum() / nsamples
        fde_all = final_displacement(output.trajectories, future, valid)
        fde = (fde_all.gather(1, best[:, None]).squeeze(1) * has).sum() / nsamples
        parts = {"nll": nll, "kl": kl, "entropy": -neg_entropy, "ade": ade, "fde": fde}
        total = (
            self.weights["nll"] * nll
            + self.weights["kl"] * kl
            + self.weights["entropy"] * neg_entropy
            + self.weights["ade"] * ade
            + self.weights["fde"] * fde
        )
        out = {k: v.detach() for k, v in parts.items()}
        out["loss"] = total.detach()
        return total, out


__all__ = ["AutoBotsEgo"]
