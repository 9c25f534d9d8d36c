"""Policy objectives of density-weighted regression (paper Eq. 9 and 11, plus a sign-consistent variant).

Every objective maps a batch of squared regression errors ``||pi(s_i) - a_i||^2`` and the batch's
per-sample coefficients to a scalar loss. The coefficients come from ``sample_coefficients``, computed
once for all of D from the density weight ``W = log P^(a|s) - log P*(a|s)`` (the estimators are frozen).

Sign analysis (docs/algorithm.md): taken literally, ``"weighted"`` descends on samples with ``W > 0`` (those
the sub-optimal density explains better) and *ascends* on expert-like samples (``W < 0``); ``"upper_bound"``
is plain BC on the batch scaled by the batch-mean weight, which turns into ascent when that mean is negative.
``"density_ratio"`` does what the paper says it wants: it weights each sample by
``exp(-tau * W / std(W))`` (a tempered density ratio ``P*/P^``; capped, then normalised to mean 1 over D), so
expert-like samples count more.
"""

from __future__ import annotations

import math

import torch as th

PAPER_OBJECTIVES = ("upper_bound", "weighted")
# "unweighted" is BC on D (the paper's "without DWR" ablation); "max_expert_density" maximises
# log P*(pi(s)|s) through the frozen expert estimator (the paper's "max ADE" ablation).
OBJECTIVES = ("upper_bound", "weighted", "density_ratio", "unweighted", "max_expert_density")


def check_objective(objective: str) -> None:
    if objective not in OBJECTIVES:
        raise ValueError(f"Unknown objective={objective!r}: choose one of {list(OBJECTIVES)}.")


def needs_density(objective: str) -> bool:
    """Whether the objective needs trained density estimators (``"unweighted"`` is BC and does not)."""
    return objective != "unweighted"


def max_expert_density_loss(log_density_of_policy_actions: th.Tensor) -> th.Tensor:
    """The "max ADE" ablation: ``-mean_i log P*(pi(s_i)|s_i)``."""
    return -log_density_of_policy_actions.mean()


def upper_bound_loss(squared_errors: th.Tensor, weights: th.Tensor) -> th.Tensor:
    """Eq. 11: ``mean_i W_i * mean_i ||pi(s_i) - a_i||^2`` over the batch (the last dimension: a stack of
    batches, one per seed, gives one loss per seed)."""
    return weights.mean(-1) * squared_errors.mean(-1)


def weighted_loss(squared_errors: th.Tensor, weights: th.Tensor) -> th.Tensor:
    """Eq. 9: ``mean_i W_i * ||pi(s_i) - a_i||^2`` over the last dimension; also the loss of ``"density_ratio"``
    and ``"unweighted"``."""
    return (weights * squared_errors).mean(-1)


LOSSES = {
    "upper_bound": upper_bound_loss,
    "weighted": weighted_loss,
    "density_ratio": weighted_loss,
    "unweighted": weighted_loss,
}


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


def effective_sample_fraction(weights: th.Tensor) -> float:
    """Kish's effective sample size of ``weights`` as a fraction of their number (1 = uniform)."""
    return float(weights.sum() ** 2 / (len(weights) * (weights**2).sum()))


def sample_coefficients(
    objective: str, density_weight: th.Tensor | None, n_samples: int, temperature: float, max_weight: float
) -> th.Tensor:
    """Per-sample coefficients the objective's loss multiplies the squared errors by.

    :param objective: one of ``OBJECTIVES``
    :param density_weight: ``W`` for every sample of D (``None`` for ``"unweighted"``)
    :param n_samples: size of D
    :param temperature: ``tau`` of ``"density_ratio"``
    :param max_weight: cap of ``"density_ratio"``'s weights before normalisation
    :return: ``(n_samples,)`` float32
    """
    check_objective(objective)
    if objective in ("unweighted", "max_expert_density"):
        return th.ones(n_samples)
    assert density_weight is not None
    if objective == "density_ratio":
        return density_ratio_weights(density_weight, temperature, max_weight)
    return density_weight
