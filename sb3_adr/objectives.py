"""Policy objectives: the paper's Eq. 9 and 11, their ablations, and the methods beyond the paper.

Every objective maps a batch of squared regression errors ``||pi(s_i) - a_i||^2`` and the batch's per-sample
coefficients to a scalar loss (one per stacked seed). The coefficients come from ``sample_coefficients``,
computed once for all of D from the density weight ``W = log P^(a|s) - log P*(a|s)`` (the estimators are
frozen); DWBC's depend on the current policy and are computed per batch (``sb3_adr.discriminators``).

Each objective is one ``Objective`` record in ``OBJECTIVES``: what it needs (the density estimators, a
discriminator), how its batches are drawn, whether seeds can be stacked. The training loop, the stacked path and
the benchmark read these records instead of comparing names.

Sign analysis (docs/algorithm.md): taken literally, ``"weighted"`` descends on samples with ``W > 0`` (those
the sub-optimal density explains better) and *ascends* on expert-like samples (``W < 0``); ``"upper_bound"``
is plain BC on the batch scaled by the batch-mean weight, which turns into ascent when that mean is negative.
``"density_ratio"`` does what the paper says it wants: it weights each sample by
``exp(-tau * W / std(W))`` (a tempered density ratio ``P*/P^``; capped, then normalised to mean 1 over D), so
expert-like samples count more. ``"anchored"`` keeps BC on D* as its first term and adds D^ only through
weights that vanish where D^ does not look like D*.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch as th


def max_expert_density_loss(log_density_of_policy_actions: th.Tensor) -> th.Tensor:
    """The "max ADE" ablation: ``-mean_i log P*(pi(s_i)|s_i)``."""
    return -log_density_of_policy_actions.mean()


def upper_bound_loss(squared_errors: th.Tensor, weights: th.Tensor) -> th.Tensor:
    """Eq. 11: ``mean_i W_i * mean_i ||pi(s_i) - a_i||^2`` over the batch (the last dimension: a stack of
    batches, one per seed, gives one loss per seed)."""
    return weights.mean(-1) * squared_errors.mean(-1)


def weighted_loss(squared_errors: th.Tensor, weights: th.Tensor) -> th.Tensor:
    """Eq. 9: ``mean_i W_i * ||pi(s_i) - a_i||^2`` over the last dimension; also the loss of ``"density_ratio"``,
    ``"unweighted"`` and ``"iswbc"``."""
    return (weights * squared_errors).mean(-1)


def two_part_loss(squared_errors: th.Tensor, coefficients: th.Tensor) -> th.Tensor:
    """A batch of two equal halves, D* rows then D^ rows: ``mean_{D*} c l + mean_{D^} c l``.

    ``"anchored"`` has ``c = 1`` on D* (BC on D*) and ``c = beta * w`` on D^; DWBC has its discriminator's
    coefficients on both halves. Summing and dividing by one half's size is the sum of the two means.
    """
    half = squared_errors.shape[-1] // 2
    return (coefficients * squared_errors).sum(-1) / half


@dataclass(frozen=True)
class Objective:
    """What an objective needs and how it trains; the one place the loop, ``learn_stacked`` and the benchmark
    look this up.

    :param name: the ``objective=`` value
    :param loss: ``(squared_errors, coefficients) -> loss`` over the last dimension (``None``: the loss is not
        a function of the squared errors, as for ``"max_expert_density"``)
    :param needs_density: phase 1 trains the two density estimators and phase 2 computes W
    :param uses_weights: the loss coefficients are computed from W
    :param batch: ``"uniform"``: one batch drawn uniformly from the policy data (D, or D* for
        ``policy_data="demonstrations"``); ``"two_part"``: ``batch_size`` rows of D* and ``batch_size`` of D^
    :param discriminator: ``None``, ``"iswbc"`` (pretrained in phase 1, then frozen) or ``"dwbc"`` (trained
        with the policy, one step per policy update)
    :param stacks: ``sb3_adr.learn_stacked`` can train seeds of it as one batched model
    """

    name: str
    loss: Callable[[th.Tensor, th.Tensor], th.Tensor] | None
    needs_density: bool = True
    uses_weights: bool = True
    batch: str = "uniform"
    discriminator: str | None = None
    stacks: bool = True


OBJECTIVES: dict[str, Objective] = {
    objective.name: objective
    for objective in (
        Objective("upper_bound", upper_bound_loss),
        Objective("weighted", weighted_loss),
        Objective("density_ratio", weighted_loss),
        # BC on D: the paper's "without DWR" ablation (with policy_data="demonstrations": BC on D*)
        Objective("unweighted", weighted_loss, needs_density=False, uses_weights=False),
        # maximises log P*(pi(s)|s) through the frozen expert estimator: the paper's "max ADE" ablation
        Objective("max_expert_density", None, uses_weights=False, stacks=False),
        Objective("anchored", two_part_loss, batch="two_part"),
        Objective("iswbc", weighted_loss, needs_density=False, uses_weights=False, discriminator="iswbc"),
        Objective(
            "dwbc",
            two_part_loss,
            needs_density=False,
            uses_weights=False,
            batch="two_part",
            discriminator="dwbc",
        ),
    )
}


def get_objective(objective: str) -> Objective:
    """The record of ``objective``, or a ``ValueError`` that lists the choices."""
    if objective not in OBJECTIVES:
        raise ValueError(f"Unknown objective={objective!r}: choose one of {list(OBJECTIVES)}.")
    return OBJECTIVES[objective]


def check_objective(objective: str) -> None:
    get_objective(objective)


def needs_density(objective: str) -> bool:
    """Whether the objective needs trained density estimators (BC and the discriminator methods do not)."""
    return get_objective(objective).needs_density


def density_ratio_weights(density_weight: th.Tensor, temperature: float = 1.0, max_weight: float = 100.0) -> th.Tensor:
    """``exp(-temperature * W / std(W))``, capped at ``max_weight``, normalised to mean 1 over the given samples.

    ``W`` is divided by its standard deviation over D first, so ``temperature`` is unit-free: the log-densities'
    scale depends on the data's dimension and the estimators' fit (W spans tens of nats on Hopper), and a raw
    ``exp(-W)`` puts nearly all the weight on a handful of samples. The cap is applied to the exponent
    (``min(-tau W / std, log max_weight)``), so no overflow is possible; the normalisation keeps the loss on BC's
    scale.
    """
    scale = density_weight.std() if density_weight.numel() > 1 else density_weight.new_ones(())
    standardized = (density_weight - density_weight.mean()) / scale.clamp(min=1e-8)
    exponent = (-temperature * standardized).clamp(max=math.log(max_weight))
    weights = th.exp(exponent - exponent.max())
    return weights / weights.mean()


def anchored_weights(
    density_weight: th.Tensor, n_suboptimal: int, temperature: float, auxiliary_weight: float
) -> th.Tensor:
    """The coefficients of ``"anchored"``: ``beta * min(1, exp(-tau (W - m*) / std(W)))`` on D^, 1 on D*.

    ``m*`` is the median of W over D*: a D^ sample the estimators find as expert-like as a typical demonstration
    gets weight ``beta``, one ``k`` standard deviations (of W over D) less expert-like gets ``beta e^{-tau k}``.
    The cap at 1 means no sample of D^ counts more than a demonstration, and the weights are *not* normalised:
    where the estimators see nothing expert-like in D^ the second term vanishes and the loss is BC on D*. That
    needs a temperature high enough for the data: ``std(W)`` over D is mostly D^'s own spread, so at a low ``tau``
    D^ keeps much weight even when W separates D* from D^ well (hopper-medium-replay: a mean D^ weight of 0.50 at
    ``tau = 0.5``, docs/algorithm.md). The tie with BC on D* in the worst case comes from choosing ``tau`` with BC
    on D* among the candidates (``sb3_adr.selection``), not from the objective at any one ``tau``; and the limit of
    a high ``tau`` is BC on D* with the policy's observation statistics, so anchor on BC with D*'s own statistics
    with ``observation_statistics="demonstrations"`` where that is the stronger BC.

    :param density_weight: W for all of D (D^ rows, then D* rows)
    :param n_suboptimal: the number of D^ rows
    :param temperature: tau, in units of the standard deviation of W over D
    :param auxiliary_weight: beta, the weight of the D^ term against BC on D*'s (0: BC on D*)
    """
    scale = density_weight.std().clamp(min=1e-8) if density_weight.numel() > 1 else density_weight.new_ones(())
    reference = density_weight[n_suboptimal:].median()
    exponent = (-temperature * (density_weight[:n_suboptimal] - reference) / scale).clamp(max=0.0)
    on_dataset = auxiliary_weight * th.exp(exponent)
    return th.cat([on_dataset, density_weight.new_ones(len(density_weight) - n_suboptimal)])


def effective_sample_fraction(weights: th.Tensor) -> float:
    """Kish's effective sample size of ``weights`` as a fraction of their number (1 = uniform; 0 if all are 0)."""
    total = float((weights**2).sum())
    return float(weights.sum() ** 2 / (len(weights) * total)) if total > 0 else 0.0


def sample_coefficients(
    objective: str,
    density_weight: th.Tensor | None,
    n_samples: int,
    temperature: float,
    max_weight: float,
    n_suboptimal: int | None = None,
    auxiliary_weight: float = 1.0,
) -> th.Tensor:
    """Per-sample coefficients the objective's loss multiplies the squared errors by.

    :param objective: one of ``OBJECTIVES``
    :param density_weight: ``W`` for every sample of D (``None`` for objectives that do not use it)
    :param n_samples: size of D
    :param temperature: ``tau`` of ``"density_ratio"`` and ``"anchored"``
    :param max_weight: cap of ``"density_ratio"``'s weights before normalisation
    :param n_suboptimal: the number of D^ rows (``"anchored"``)
    :param auxiliary_weight: ``beta`` of ``"anchored"``
    :return: ``(n_samples,)`` float32
    """
    record = get_objective(objective)
    if not record.uses_weights:
        return th.ones(n_samples)
    assert density_weight is not None
    if objective == "density_ratio":
        return density_ratio_weights(density_weight, temperature, max_weight)
    if objective == "anchored":
        assert n_suboptimal is not None
        return anchored_weights(density_weight, n_suboptimal, temperature, auxiliary_weight)
    return density_weight


def weight_statistics(
    objective: str, coefficients: th.Tensor, density_weight: th.Tensor | None, n_suboptimal: int
) -> dict[str, float]:
    """What the weights do, as numbers for a benchmark record (the logger gets the same at phase 3's start).

    ``weight_mean_on_dataset`` / ``..._on_demonstrations``: the mean of W on D^ and on D*;
    ``demonstrations_share``: the share of the loss's total weight that falls on D* samples, in expectation over
    batches (the row share for BC on D; 1 for BC on D*); ``effective_sample_fraction``: Kish's effective sample
    size of the coefficients over the rows the loss draws from, as a fraction of their number.
    """
    stats: dict[str, float] = {}
    if density_weight is not None:
        stats["weight_mean_on_dataset"] = float(density_weight[:n_suboptimal].mean())
        stats["weight_mean_on_demonstrations"] = float(density_weight[n_suboptimal:].mean())
    record = get_objective(objective)
    if record.batch == "two_part":
        # each batch: as many D* rows as D^ rows; D* rows weigh 1 (anchored)
        on_dataset = coefficients[:n_suboptimal]
        mean_on_dataset = float(on_dataset.mean())
        stats["demonstrations_share"] = 1.0 / (1.0 + mean_on_dataset)
        stats["effective_sample_fraction"] = effective_sample_fraction(on_dataset)
    else:
        total = float(coefficients.sum())
        stats["demonstrations_share"] = float(coefficients[n_suboptimal:].sum()) / total if total else float("nan")
        stats["effective_sample_fraction"] = effective_sample_fraction(coefficients)
    return stats
