"""Discriminators of the two same-family baselines: ISW-BC and DWBC, written from their papers' equations.

Both learn to tell D* from the other data and turn the discriminator's output into BC weights; neither uses the
density estimators of ADR. Observations enter normalised with the policy's statistics and actions scaled to
[-1, 1] by the policy's action bounds, so the networks see the data the policy sees.

- **ISW-BC** (Li et al., "Imitation Learning from Imperfection", NeurIPS 2023): a discriminator ``c(s, a)``
  between D* (label 1) and the union ``D = D^ u D*`` (label 0), with a gradient penalty
  ``(||grad log(c / (1 - c))|| - 1)^2`` on interpolates of expert / union and union / union samples (weight 1, as
  their code). ``w = c / (1 - c)`` estimates ``d*(s,a) / d_D(s,a)``; the policy minimises
  ``E_D[1(w >= delta) w l]`` (``delta = 0``). We train the discriminator first and freeze it, as the paper's
  algorithm is written; the released code trains both at once.
- **DWBC** (Xu et al., ICML 2022): a discriminator ``d(s, a, log pi(a|s))`` trained by positive-unlabeled
  learning (D* positive, D^ unlabeled, class prior ``eta = 0.5``), output clipped to [0.1, 0.9]; the policy
  minimises ``alpha E_D*[l] - E_D*[(eta / (d (1 - d)) + 1) l] + E_D^[(1 / (1 - d) - 1) 1(d >= 0.5) l]``
  (``alpha = 7.5``). Our policy is deterministic, so ``log pi`` is the log-density of a Gaussian with fixed
  standard deviation ``DWBC_POLICY_STD`` around ``pi(s)`` (per action dimension, as their per-dimension input),
  and ``l`` is the squared error (the policy loss is a sum of multiples of ``l``: the constant of the
  log-density does not change its gradient). The released code steps the discriminator on every 100th
  iteration; we step it on every policy update, as the paper's alternating scheme.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch as th
from torch import nn
from torch.nn import functional as F

# ISW-BC
ISWBC_GRADIENT_PENALTY = 1.0
ISWBC_THRESHOLD = 0.0  # delta: samples with w < delta are dropped (0: none)
_ISWBC_EPS = 1e-3  # as the released code, inside the log-ratio of the gradient penalty and the weights
# DWBC (the released code's defaults)
DWBC_ALPHA = 7.5
DWBC_ETA = 0.5
DWBC_POLICY_STD = 0.1
DWBC_LOG_PI_RANGE = (-20.0, 10.0)
DWBC_CLIP = (0.1, 0.9)


def _mlp(in_dim: int, hidden: int) -> nn.Sequential:
    """``in -> hidden -> hidden -> 1`` with ReLUs."""
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1)
    )


class ISWBCDiscriminator(nn.Module):
    """``c(s, a)`` as a logit: ``(s, a) -> 256 -> 256 -> 1`` (ReLU), as the released code's critic."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_dim: int = 256) -> None:
        super().__init__()
        self.net = _mlp(obs_dim + act_dim, hidden_dim)

    def forward(self, inputs: th.Tensor) -> th.Tensor:
        return self.net(inputs).squeeze(-1)

    def loss(self, expert_inputs: th.Tensor, union_inputs: th.Tensor, generator: th.Generator | None) -> th.Tensor:
        """Logistic loss (D* = 1, union = 0) plus the gradient penalty on interpolates."""
        expert_logits, union_logits = self(expert_inputs), self(union_inputs)
        classification = F.binary_cross_entropy_with_logits(
            expert_logits, th.ones_like(expert_logits)
        ) + F.binary_cross_entropy_with_logits(union_logits, th.zeros_like(union_logits))
        n = min(len(expert_inputs), len(union_inputs))
        mix = th.rand(n, 1, device=union_inputs.device, generator=generator)
        shuffled = union_inputs[th.randperm(len(union_inputs), device=union_inputs.device, generator=generator)]
        mixed = th.cat(
            [mix * expert_inputs[:n] + (1 - mix) * union_inputs[:n], mix * shuffled[:n] + (1 - mix) * union_inputs[:n]]
        ).requires_grad_(True)
        log_ratio = _log_ratio(self(mixed))
        (gradient,) = th.autograd.grad(log_ratio.sum(), mixed, create_graph=True)
        penalty = (gradient.norm(dim=-1) - 1.0).pow(2).mean()
        return classification + ISWBC_GRADIENT_PENALTY * penalty

    @th.no_grad()
    def weights(self, inputs: th.Tensor, chunk_size: int = 65536) -> th.Tensor:
        """``w = c / (1 - c)`` (the released code's form, with its epsilon), zero below ``ISWBC_THRESHOLD``."""
        ratios = th.cat([th.exp(_log_ratio(self(chunk))) for chunk in inputs.split(chunk_size)])
        return th.where(ratios >= ISWBC_THRESHOLD, ratios, th.zeros_like(ratios))


def _log_ratio(logits: th.Tensor) -> th.Tensor:
    """``log(c / (1 - c))`` as the released code computes it: ``-log(1 / (c + eps) - 1 + eps)``."""
    return -th.log(1.0 / (th.sigmoid(logits) + _ISWBC_EPS) - 1.0 + _ISWBC_EPS)


class DWBCDiscriminator(nn.Module):
    """``d(s, a, log pi)``: ``(s, a) -> 128`` and ``log pi -> 128`` (ReLU), concatenated, ``-> 256 -> 1``,
    sigmoid, clipped to [0.1, 0.9] (the released code's network)."""

    def __init__(self, obs_dim: int, act_dim: int) -> None:
        super().__init__()
        self.state_action = nn.Linear(obs_dim + act_dim, 128)
        self.log_pi = nn.Linear(act_dim, 128)
        self.hidden = nn.Linear(256, 256)
        self.out = nn.Linear(256, 1)

    def forward(self, inputs: th.Tensor, log_pi: th.Tensor) -> th.Tensor:
        low, high = DWBC_LOG_PI_RANGE
        log_pi = (log_pi.clamp(low, high) - low) / (high - low)
        hidden = th.cat([F.relu(self.state_action(inputs)), F.relu(self.log_pi(log_pi))], -1)
        return th.sigmoid(self.out(F.relu(self.hidden(hidden)))).squeeze(-1).clamp(*DWBC_CLIP)


def dwbc_log_pi(predicted: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """Per-dimension ``log N(a; pi(s), DWBC_POLICY_STD^2)`` (actions in the [-1, 1] scale)."""
    std = DWBC_POLICY_STD
    return -0.5 * ((actions - predicted) / std).pow(2) - math.log(std) - 0.5 * math.log(2 * math.pi)


def dwbc_discriminator_loss(expert_d: th.Tensor, dataset_d: th.Tensor) -> th.Tensor:
    """Positive-unlabeled loss: ``E_D*[-log d] + E_D^[-log(1 - d)] / eta + E_D*[log(1 - d)]`` over the last
    dimension (a stack of batches, one per seed, gives one loss per seed)."""
    return (-th.log(expert_d) - th.log(1 - dataset_d) / DWBC_ETA + th.log(1 - expert_d)).mean(-1)


def dwbc_step(
    discriminator: Callable[[th.Tensor, th.Tensor], th.Tensor],
    optimizer: th.optim.Optimizer,
    inputs: th.Tensor,
    predicted: th.Tensor,
    actions: th.Tensor,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """One step of DWBC's discriminator on a batch of D* rows then as many D^ rows (``inputs`` as the network
    takes them, the detached policy actions ``predicted`` and the data's ``actions`` in [-1, 1]; leading
    dimensions: seeds of a stack). Returns the policy loss's coefficients from the outputs *before* the step,
    as the released code, and the mean output on the D* and on the D^ half."""
    d = discriminator(inputs, dwbc_log_pi(predicted, actions))
    half = d.shape[-1] // 2
    optimizer.zero_grad(set_to_none=True)
    dwbc_discriminator_loss(d[..., :half], d[..., half:]).sum().backward()
    optimizer.step()
    d = d.detach()
    return dwbc_coefficients(d[..., :half], d[..., half:]), d[..., :half].mean(-1), d[..., half:].mean(-1)


def dwbc_coefficients(expert_d: th.Tensor, dataset_d: th.Tensor) -> th.Tensor:
    """The per-sample multipliers of ``l`` in DWBC's policy loss, D* half then D^ half (no gradient)."""
    expert_d, dataset_d = expert_d.detach(), dataset_d.detach()
    on_expert = DWBC_ALPHA - (DWBC_ETA / (expert_d * (1 - expert_d)) + 1.0)
    on_dataset = th.where(dataset_d >= 0.5, 1.0 / (1.0 - dataset_d) - 1.0, th.zeros_like(dataset_d))
    return th.cat([on_expert, on_dataset], -1)
