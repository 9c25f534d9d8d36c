"""ADR: Adversarial Density Weighted Regression as a Stable-Baselines3 algorithm.

Read top to bottom: the constructor resolves the data (D^ = ``dataset``, D* = the top ``n_demos`` episodes of
``demonstrations``, D = D^ u D*); ``ADR.pretrain_density`` trains the two density estimators (phase 1);
``ADR.compute_density_weights`` evaluates ``W = log P^(a|s) - log P*(a|s)`` once for all of D (phase 2);
``ADR.learn`` runs density-weighted regression, one callback step per policy update (phase 3).
Models are saved without pickle (see ``sb3_adr.serialization``).
"""

from __future__ import annotations

import json
import numbers
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from minari import MinariDataset
from stable_baselines3.common import utils
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback, ProgressBarCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.utils import check_for_correct_spaces
from stable_baselines3.common.vec_env import VecEnv, unwrap_vec_normalize

from sb3_adr import density_file, serialization
from sb3_adr.data import (
    DEFAULT_DATASETS,
    DatasetNotFoundError,
    TransitionSet,
    check_action_space,
    check_same_spaces,
    dataset_name,
    episode_subset,
    flat_observation_space,
    flatten_batch,
    is_flattened_view,
    load_transitions,
    observation_statistics,
    recover_env,
    resolve_dataset,
    select_episodes,
    with_action_noise,
)
from sb3_adr.datasets.advice import advice_for
from sb3_adr.density import (
    DENSITY_ESTIMATORS,
    VAE,
    adversarial_density_term,
    adversarial_density_term_from_log_density,
    chunked_log_density,
    codebook_usage,
    make_density_estimator,
)
from sb3_adr.discriminators import (
    DWBCDiscriminator,
    ISWBCDiscriminator,
    dwbc_step,
)
from sb3_adr.envs import make_env
from sb3_adr.objectives import (
    get_objective,
    max_expert_density_loss,
    sample_coefficients,
    weight_statistics,
)
from sb3_adr.policies import ADRPolicy
from sb3_adr.progress import PhaseProgress
from sb3_adr.training_data import TrainingData

SelfADR = TypeVar("SelfADR", bound="ADR")
# ISW-BC's and DWBC's discriminators: Adam at 1e-4, as both released codes
DISCRIMINATOR_LEARNING_RATE = 1e-4


class _UpdateProgressBar(ProgressBarCallback):
    """SB3's progress bar, advanced by one per policy update (ADR has no env steps)."""

    def _on_step(self) -> bool:
        self.pbar.update(1)
        return True


# the public code's ADE step (trainer.py, dual_estimation_objective_optim) keeps its default num_samples=10
PUBLIC_ADE_IMPORTANCE_SAMPLES = 10


def _check_positive(name: str, value: Any, integer: bool = True) -> int | float:
    """``value`` as a plain positive ``int`` (or ``float``); numpy scalars are accepted (a saved model is JSON)."""
    kind = numbers.Integral if integer else numbers.Real
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, kind) or not value > 0:
        what = "a positive integer" if integer else "a positive number"
        raise ValueError(f"`{name}` must be {what}, got {value!r}.")
    return int(value) if integer else float(value)


def _refuse_observation_normalisation(env: gym.Env | VecEnv) -> None:
    """ADR learns from the datasets' raw observations and normalises them itself (``normalize_observations``):
    behind ``VecNormalize(norm_obs=True)`` the policy would see observations normalised twice."""
    vec_normalize = unwrap_vec_normalize(env) if isinstance(env, VecEnv) else None
    if vec_normalize is not None and vec_normalize.norm_obs:
        raise ValueError(
            "The env is wrapped in VecNormalize(norm_obs=True), but ADR learns from the datasets' raw observations "
            "and normalises them itself (normalize_observations=True): the policy would see observations "
            "normalised twice. Pass the env without VecNormalize, or with VecNormalize(..., norm_obs=False)."
        )


def _plain(value: Any) -> Any:
    """Numpy scalars and paths inside (nested) kwargs as the plain Python values JSON can hold: the model file is
    JSON, and a value that cannot be written would only fail at the first ``save``, after training."""
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(item) for item in value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


class ADR(BaseAlgorithm):
    """Adversarial Density Weighted Regression (Zhang et al.): offline imitation from a few demonstrations
    plus a dataset of unknown quality. No rewards are used for training.

    :param policy: the policy model (``"MlpPolicy"`` or ``sb3_adr.policies.ADRPolicy``)
    :param env: a Gymnasium env, an env id, or ``None`` (recovered from the dataset's metadata). It gives the
        spaces and is what callbacks evaluate on; ``learn`` never steps it. Dict observations are flattened
        (``gymnasium.wrappers.FlattenObservation``).
    :param dataset: D^, the data of unknown quality: a Minari id or a ``MinariDataset`` (a filtered one too: its
        episodes are saved with the model). ``model.dataset`` keeps what was passed; the file saves its id.
        ``None`` with a known env id uses ``sb3_adr.data.DEFAULT_DATASETS``.
    :param demonstrations: the expert data, a Minari id or a ``MinariDataset``; D* is its top ``n_demos``
        episodes by return
    :param n_demos: number of demonstration episodes (paper: 5 for Gym-MuJoCo, 1 for Adroit / Kitchen)
    :param learning_rate: policy learning rate (1e-4), a float or a schedule
    :param batch_size: policy batch size (64)
    :param objective: ``"upper_bound"`` (Eq. 11, the paper's choice), ``"weighted"`` (Eq. 9),
        ``"density_ratio"`` (sign-consistent: weights ``exp(-tau W)`` normalised to mean 1), ``"unweighted"``
        (BC on D, the "without DWR" ablation), ``"max_expert_density"`` (the "max ADE" ablation); beyond the
        paper: ``"anchored"`` (BC on D* plus D^ weighted by a tempered, capped density ratio; see
        ``sb3_adr.objectives.anchored_weights``), and the baselines ``"iswbc"`` and ``"dwbc"``
        (``sb3_adr.discriminators``)
    :param density_estimator: ``"vqvae"`` (the paper's practical choice) or ``"vae"``
    :param density_steps: gradient steps of each estimator (1e5), or of ISW-BC's discriminator
    :param density_learning_rate: estimators' Adam learning rate (1e-3)
    :param density_batch_size: estimators' batch size (64)
    :param density_kwargs: extra estimator arguments (``hidden_dim``, ``latent_dim``, ``beta``,
        ``codebook_size``, ``straight_through``, ``codebook_reset``; see ``sb3_adr.density.VQVAE``)
    :param ade_weight: lambda, the weight of the ADE term in the expert estimator's loss (1.0; 0 = "without ADE")
    :param ade_update: how the expert estimator minimises ``ELBO + lambda * ADE`` each step: ``"separate"`` (an
        ELBO step on a D* batch, then an ADE step on another D* batch and a D^ batch, with ``n_importance_samples``),
        ``"public"`` (the public code's: the ADE step reuses the ELBO step's D* batch and uses
        ``PUBLIC_ADE_IMPORTANCE_SAMPLES = 10`` importance samples; W still uses ``n_importance_samples``) or
        ``"joint"`` (one step on the sum, as the paper's Eq. 7 is written, from one pass over a D^ and a D* batch:
        about 1.3x cheaper; see docs/performance.md)
    :param n_importance_samples: L, importance samples of the log-density (1)
    :param normalize_observations: normalise observations with D's statistics (kept inside the saved policy)
    :param density_from: path of estimators saved by ``save_density``, reused instead of pretraining
    :param weight_temperature: tau of ``"density_ratio"`` and ``"anchored"``, in units of the standard deviation
        of W over D
    :param max_weight: cap of ``"density_ratio"``'s weights before normalisation
    :param auxiliary_weight: beta of ``"anchored"``: the weight of its D^ term against BC on D* (0: BC on D*)
    :param policy_data: ``"all"`` (``D = D^ u D*``, the paper) or ``"demonstrations"`` (``D*`` only: BC on ``D*``)
    :param observation_statistics: whose statistics normalise the policy's observations: ``"all"`` (D's, the
        paper) or ``"demonstrations"`` (D*'s own, what BC on D* alone would use). The estimators always use D's.
    :param demonstrations_action_noise: ``w`` of the paper's robustness study: D*'s actions become
        ``a + w N(0, 1)``, clipped to the action bounds, drawn once from ``seed`` when the data is read (0: as
        recorded). Every phase sees the noisy D* (the estimators, W and the policy's data alike). The draw's seed
        (``seed``, or fresh entropy without one) is saved with the model: a loaded model reads the same D*
    :param density_log_interval: estimator steps between log lines during pretraining
    :param density_precision: ``"float32"`` (default) or ``"bfloat16"``: run the estimators' matmuls under
        bfloat16 autocast (the log-density arithmetic stays float32), faster on CPUs with AVX512-BF16 / AMX and on GPUs
    :param download: download dataset ids that are not local with Minari's mechanism
    :param policy_kwargs: extra policy arguments (``net_arch``, ``activation_fn``)
    :param tensorboard_log: TensorBoard log directory (a ``str`` or a path; stored as ``str``)
    :param verbose: 0 silent, 1 info
    :param seed: random seed
    :param device: ``"cpu"``, ``"cuda"`` or ``"auto"``
    :param _init_setup_model: build networks and load data at construction (``False`` is used by ``load``)
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": ADRPolicy}
    policy: ADRPolicy
    expert_density: VAE
    suboptimal_density: VAE

    def __init__(
        self,
        policy: str | type[ADRPolicy] = "MlpPolicy",
        env: GymEnv | str | None = None,
        dataset: MinariDataset | str | None = None,
        demonstrations: MinariDataset | str | None = None,
        n_demos: int = 5,
        learning_rate: float | Schedule = 1e-4,
        batch_size: int = 64,
        objective: str = "upper_bound",
        density_estimator: str = "vqvae",
        density_steps: int = 100_000,
        density_learning_rate: float = 1e-3,
        density_batch_size: int = 64,
        density_kwargs: dict[str, Any] | None = None,
        ade_weight: float = 1.0,
        ade_update: str = "separate",
        n_importance_samples: int = 1,
        normalize_observations: bool = True,
        density_from: str | Path | None = None,
        weight_temperature: float = 1.0,
        max_weight: float = 100.0,
        auxiliary_weight: float = 1.0,
        policy_data: str = "all",
        observation_statistics: str = "all",
        demonstrations_action_noise: float = 0.0,
        density_log_interval: int = 1000,
        density_precision: str = "float32",
        download: bool = True,
        policy_kwargs: dict[str, Any] | None = None,
        tensorboard_log: str | Path | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        get_objective(objective)  # a clear error for an unknown name
        if density_estimator not in DENSITY_ESTIMATORS:
            raise ValueError(
                f"Unknown density_estimator={density_estimator!r}: choose one of {sorted(DENSITY_ESTIMATORS)}."
            )
        if density_precision not in ("float32", "bfloat16"):
            raise ValueError(f"Unknown density_precision={density_precision!r}: choose 'float32' or 'bfloat16'.")
        if ade_update not in ("separate", "public", "joint"):
            raise ValueError(
                f"Unknown ade_update={ade_update!r}: choose 'separate', 'public' (the public code's) or 'joint' "
                "(Eq. 7)."
            )
        if policy_data not in ("all", "demonstrations"):
            raise ValueError(f"Unknown policy_data={policy_data!r}: choose 'all' (D^ u D*) or 'demonstrations'.")
        if observation_statistics not in ("all", "demonstrations"):
            raise ValueError(
                f"Unknown observation_statistics={observation_statistics!r}: choose 'all' (D's statistics) or "
                "'demonstrations' (D*'s)."
            )
        if not demonstrations_action_noise >= 0.0:
            raise ValueError(
                f"demonstrations_action_noise={demonstrations_action_noise!r}: give the noise's standard deviation, "
                ">= 0 (0: the demonstrations as recorded)."
            )
        if get_objective(objective).batch == "two_part" and policy_data != "all":
            raise ValueError(
                f"objective={objective!r} draws its batches from D* and D^ itself: it takes policy_data='all'."
            )
        batch_size = _check_positive("batch_size", batch_size)
        density_steps = _check_positive("density_steps", density_steps)
        density_batch_size = _check_positive("density_batch_size", density_batch_size)
        n_importance_samples = _check_positive("n_importance_samples", n_importance_samples)
        n_demos = _check_positive("n_demos", n_demos)
        density_log_interval = _check_positive("density_log_interval", density_log_interval)
        density_learning_rate = _check_positive("density_learning_rate", density_learning_rate, integer=False)
        weight_temperature = _check_positive("weight_temperature", weight_temperature, integer=False)
        max_weight = _check_positive("max_weight", max_weight, integer=False)
        if isinstance(auxiliary_weight, (bool, np.bool_)) or not (
            isinstance(auxiliary_weight, numbers.Real) and auxiliary_weight >= 0
        ):
            raise ValueError(f"`auxiliary_weight` must be a number >= 0, got {auxiliary_weight!r}.")
        if not callable(learning_rate):
            learning_rate = _check_positive("learning_rate", learning_rate, integer=False)
        if isinstance(ade_weight, (bool, np.bool_)) or not (isinstance(ade_weight, numbers.Real) and ade_weight >= 0):
            raise ValueError(f"`ade_weight` must be a number >= 0, got {ade_weight!r}.")

        self.dataset = dataset
        self.demonstrations = demonstrations
        # The episodes of a filtered MinariDataset (None: all), saved with the ids so a loaded model reads them.
        self.dataset_episodes: list[int] | None = None
        self.demonstrations_episodes: list[int] | None = None
        self.n_demos = n_demos
        self.batch_size = batch_size
        self.objective = objective
        self.density_estimator = density_estimator
        self.density_steps = density_steps
        self.density_learning_rate = density_learning_rate
        self.density_batch_size = density_batch_size
        self.density_kwargs = _plain(dict(density_kwargs or {}))
        self.ade_weight = float(ade_weight)
        self.ade_update = ade_update
        self.n_importance_samples = n_importance_samples
        self.normalize_observations = normalize_observations
        self.density_from = None if density_from is None else str(density_from)
        self.weight_temperature = float(weight_temperature)
        self.max_weight = float(max_weight)
        self.auxiliary_weight = float(auxiliary_weight)
        self.policy_data = policy_data
        self.observation_statistics = observation_statistics
        self.demonstrations_action_noise = float(demonstrations_action_noise)
        self.density_log_interval = density_log_interval
        self.density_precision = density_precision
        self.download = download
        self.density_trained = False
        self.discriminator_trained = False  # ISW-BC's, pretrained in phase 1 (DWBC's trains with the policy)
        self.density_weights: th.Tensor | None = None
        # What W was computed on (``data_hash`` of D), saved with it: a model loaded with other data of the
        # same size (another dataset, remade data under the same id) must not regress with the old W.
        self.density_weights_data_hash: str | None = None
        self._data: dict[str, TransitionSet] | None = None
        self._training: TrainingData | None = None  # D on the device, from training_data()
        # the observation space of the data (Dict for Kitchen); predict() takes observations of this space
        self.dataset_observation_space: spaces.Space | None = None
        self._logger = None  # SB3 sets it in learn; the estimators' phase may come first
        self._weight_statistics: dict[str, float] = {}
        self._parameters_set = False  # by set_parameters (ADR.load too): predict then needs no training first
        self._warned_untrained = False
        # what D*'s action noise is drawn from: kept in the model file, so that a loaded model (with a new seed too)
        # reads the same D*; without a seed, from fresh entropy (two unseeded models get different noise)
        fresh = int(np.random.SeedSequence().entropy % 2**63) if demonstrations_action_noise else None
        self.demonstrations_noise_seed = seed if seed is not None else fresh

        if isinstance(env, str):
            env = make_env(env)
        if _init_setup_model:
            env = self._resolve_data(env)
        if env is not None:
            env = self._flatten_env(env)

        super().__init__(
            policy=policy,
            env=env,
            learning_rate=learning_rate,
            policy_kwargs=_plain(policy_kwargs),
            tensorboard_log=None if tensorboard_log is None else str(tensorboard_log),
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=(spaces.Box,),
        )
        if env is None and self._data is not None:
            self.observation_space = flat_observation_space(self.dataset_observation_space)
            self.action_space = self._dataset_action_space
        self._warn_if_not_saveable()
        if _init_setup_model:
            self._setup_model()

    def _warn_if_not_saveable(self) -> None:
        """Say now, not at the first ``save`` or checkpoint hours into training, when the kwargs cannot be saved
        (the model file is JSON: e.g. an ``activation_fn`` outside ``sb3_adr.policies.ACTIVATIONS``)."""
        try:
            serialization.encode_policy_kwargs(self.policy_kwargs)
            json.dumps(self.density_kwargs)
        except (TypeError, ValueError) as error:
            warnings.warn(
                f"This model will train but cannot be saved (ADR.save, CheckpointCallback): {error}", stacklevel=3
            )

    # ------------------------------------------------------------------ data
    def _resolve_data(self, env: gym.Env | VecEnv | None) -> gym.Env | VecEnv | None:
        """Resolve ``dataset`` and ``demonstrations``, check their spaces, read D^ and D* (fail fast)."""
        if self.dataset is None and self.demonstrations is None:
            env_id = _env_id(env)
            if env_id not in DEFAULT_DATASETS:
                raise ValueError(
                    "ADR needs `dataset` (data of unknown quality) and `demonstrations` (expert data), as Minari ids "
                    f"or MinariDatasets. Defaults exist only for {sorted(DEFAULT_DATASETS)}; env is {env_id!r}."
                )
            self.dataset, self.demonstrations = DEFAULT_DATASETS[env_id]
        if self.dataset is None or self.demonstrations is None:
            missing = "dataset" if self.dataset is None else "demonstrations"
            raise ValueError(
                f"`{missing}` is missing: ADR needs both `dataset` and `demonstrations`. To take the demonstrations "
                "from the same dataset (as the paper does for Adroit and Kitchen), pass it twice with n_demos=1."
            )
        # An id (a loaded model's) is restricted to the episodes the model recorded; a MinariDataset is taken as is.
        dataset = _resolve_with_advice(self.dataset, "dataset", self.download)
        if isinstance(self.dataset, str):
            dataset = select_episodes(dataset, self.dataset_episodes, "dataset")
        demonstrations = _resolve_with_advice(self.demonstrations, "demonstrations", self.download)
        if isinstance(self.demonstrations, str):
            demonstrations = select_episodes(demonstrations, self.demonstrations_episodes, "demonstrations")
        check_same_spaces(
            dataset.observation_space,
            dataset.action_space,
            demonstrations,
            "demonstrations",
            f"`dataset` ({dataset_name(dataset)})",
        )
        if self.dataset_observation_space is not None:  # a loaded model: its spaces are fixed, the data must fit
            check_same_spaces(self.dataset_observation_space, self.action_space, dataset, "dataset", "the model")
        if env is None:
            env = recover_env(dataset)
        env_obs_space, env_act_space = env.observation_space, env.action_space
        if isinstance(env, VecEnv) and self.dataset_observation_space is not None:
            env_obs_space = self.dataset_observation_space  # an attached VecEnv shows the flattened view
        elif is_flattened_view(env_obs_space, dataset.observation_space):
            env_obs_space = dataset.observation_space  # flattened by the user (a VecEnv of Dict envs needs it)
        check_action_space(env_act_space, "the env")
        check_same_spaces(env_obs_space, env_act_space, dataset, "dataset", "the env", env_id=_env_id(env))
        self.dataset_observation_space = dataset.observation_space
        self._dataset_action_space = dataset.action_space
        suboptimal = load_transitions(dataset, "dataset")
        expert = load_transitions(demonstrations, "demonstrations", top_k=self.n_demos)
        if self.demonstrations_action_noise > 0:
            noise, seed = self.demonstrations_action_noise, self.demonstrations_noise_seed
            expert = with_action_noise(expert, noise, dataset.action_space, seed)
        self._data = {"suboptimal": suboptimal, "expert": expert}
        self._training = None  # rebuilt from these on first use
        self.dataset_episodes, self.demonstrations_episodes = episode_subset(dataset), episode_subset(demonstrations)
        return env

    def _flatten_env(self, env: gym.Env | VecEnv) -> gym.Env | VecEnv:
        """Keep the env's own observation space for ``predict``; give SB3 a flat-Box view of the env."""
        check_action_space(env.action_space, "the env")
        _refuse_observation_normalisation(env)
        if self.dataset_observation_space is None:
            self.dataset_observation_space = env.observation_space
        if isinstance(env.observation_space, spaces.Box):
            return env
        if isinstance(env, VecEnv):
            raise ValueError(
                f"The VecEnv has a {type(env.observation_space).__name__} observation space: wrap each env with "
                "gymnasium.wrappers.FlattenObservation before vectorising it, or pass a plain gymnasium.Env."
            )
        return gym.wrappers.FlattenObservation(env)

    def set_env(self, env: GymEnv | str, force_reset: bool = True) -> None:
        """SB3's ``set_env`` for an offline algorithm: any number of envs (``learn`` never steps them; they are for
        callbacks), Dict observations flattened as at construction, and a model loaded without an env takes one.

        :param env: a Gymnasium env, a VecEnv or an env id, with the spaces the model was trained for
        :param force_reset: kept for SB3's signature (ADR keeps no last observation)
        """
        if isinstance(env, str):
            env = make_env(env)
        env = self._wrap_env(self._flatten_env(env), self.verbose)
        check_for_correct_spaces(env, self.observation_space, self.action_space)
        self._vec_normalize_env = unwrap_vec_normalize(env)
        if force_reset:
            self._last_obs = None
        self.n_envs = env.num_envs
        self.env = env

    def training_data(self) -> TrainingData:
        """D = D^ u D* on the model's device (``sb3_adr.training_data``), built on first use: a loaded model reads
        its datasets only when it trains or computes W."""
        if self._training is None:
            if self._data is None:
                self._resolve_data(self.env)
                assert self._data is not None
            self._training = TrainingData.build(self._data["suboptimal"], self._data["expert"], self.device)
            if not self.density_trained:  # a loaded model built its estimators before the data was read
                mean, std = observation_statistics(self._training.observations.cpu().numpy())
                for estimator in (self.expert_density, self.suboptimal_density):
                    estimator.set_observation_statistics(mean, std)
        return self._training

    def demonstration_states(self) -> np.ndarray:
        """The flat observations of D* (the top ``n_demos`` episodes), e.g. for ``sb3_adr.selection``."""
        if self._data is None:
            self._resolve_data(self.env)
            assert self._data is not None
        return self._data["expert"].observations

    # ----------------------------------------------------------------- model
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        # ADR's own generator for batches and latent samples: a model's training depends only on its seed,
        # not on what else used the global RNG in between.
        self._generator = th.Generator(device=self.device)
        if self.seed is None:
            self._generator.seed()
        else:
            self._generator.manual_seed(self.seed)
        policy_kwargs = dict(self.policy_kwargs)
        policy_kwargs.setdefault("normalize_observations", self.normalize_observations)
        self.policy = self.policy_class(self.observation_space, self.action_space, self.lr_schedule, **policy_kwargs)
        self.policy = self.policy.to(self.device)
        obs_dim = int(np.prod(self.observation_space.shape))
        act_dim = int(np.prod(self.action_space.shape))
        self.expert_density = self._new_estimator(obs_dim, act_dim)
        self.suboptimal_density = self._new_estimator(obs_dim, act_dim)
        self._setup_discriminator(obs_dim, act_dim)
        if self._data is not None:
            observations = np.concatenate([self._data["suboptimal"].observations, self._data["expert"].observations])
            mean, std = observation_statistics(observations)
            for module in (self.policy, self.expert_density, self.suboptimal_density):
                module.set_observation_statistics(mean, std)
            if self.observation_statistics == "demonstrations":
                self.policy.set_observation_statistics(*observation_statistics(self._data["expert"].observations))
        if self.density_from is not None and not self.density_trained:
            self._load_density(self.density_from, f"density_from={self.density_from!r}")

    def _setup_discriminator(self, obs_dim: int, act_dim: int) -> None:
        """ISW-BC's or DWBC's discriminator (and its optimizer), for the objectives that have one."""
        kind = get_objective(self.objective).discriminator
        self.discriminator: th.nn.Module | None = None
        self.discriminator_optimizer: th.optim.Optimizer | None = None
        if kind is None:
            return
        network = ISWBCDiscriminator if kind == "iswbc" else DWBCDiscriminator
        self.discriminator = network(obs_dim, act_dim).to(self.device)
        self.discriminator_optimizer = th.optim.Adam(self.discriminator.parameters(), lr=DISCRIMINATOR_LEARNING_RATE)

    def _get_policy_from_name(self, policy_name: str) -> type[BasePolicy]:
        """SB3's lookup, with an error that lists what exists (SB3 says only "unknown")."""
        if policy_name not in self.policy_aliases:
            raise ValueError(
                f"Policy {policy_name!r} unknown: ADR has only {sorted(self.policy_aliases)} (or pass the class "
                "sb3_adr.policies.ADRPolicy). Image and Dict observations are flattened, so there is no CnnPolicy "
                "or MultiInputPolicy."
            )
        return self.policy_aliases[policy_name]

    def _new_estimator(self, obs_dim: int, act_dim: int) -> VAE:
        estimator = make_density_estimator(
            self.density_estimator,
            obs_dim,
            act_dim,
            self.action_space.low,
            self.action_space.high,
            **self.density_kwargs,
        )
        return estimator.to(self.device)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        """The policy and its optimizer; the estimators only once trained (untrained ones are not worth 10 MB)."""
        modules = ["policy", "policy.optimizer"]
        if self.density_trained:
            modules += ["expert_density", "suboptimal_density"]
        if self.discriminator is not None:
            modules += ["discriminator", "discriminator_optimizer"]
        return modules, []

    # --------------------------------------------------------------- phase 1
    def pretrain_density(self, progress_bar: bool = False) -> None:
        """Phase 1: train both estimators, ``density_steps`` each, side by side; then freeze them.

        Per step, as the public code's two steps (``ade_update="separate"``): the expert estimator takes one ELBO
        step on a D* batch and then one step on ``ade_weight`` x the ADE term (a fresh D* batch and a D^ batch;
        ``"public"``: the ELBO's D* batch again, with 10 importance samples, as the public code); with
        ``"joint"`` one step on the sum (paper Eq. 7). The sub-optimal estimator takes one ELBO step on a D^
        batch (lambda = 0, which the paper says suffices).

        :param progress_bar: show a progress bar over the steps (at ``verbose >= 1`` the phase's size and its
            estimated duration are printed either way)
        """
        self.training_data()
        if self._logger is None:
            self._logger = utils.configure_logger(self.verbose, self.tensorboard_log, "ADR_density", True)
        # fused Adam: the same update in one kernel, cheaper on CPU (docs/performance.md)
        expert_optimizer = th.optim.Adam(self.expert_density.parameters(), lr=self.density_learning_rate, fused=True)
        suboptimal_optimizer = th.optim.Adam(
            self.suboptimal_density.parameters(), lr=self.density_learning_rate, fused=True
        )
        for estimator in (self.expert_density, self.suboptimal_density):
            estimator.train().requires_grad_(True)
        sums = th.zeros(3, device=self.device)
        start = time.time()
        progress = PhaseProgress(
            "phase 1/3: density estimators", self.density_steps, "steps", progress_bar, self.verbose
        )
        for step in range(1, self.density_steps + 1):
            sums += self._density_step(expert_optimizer, suboptimal_optimizer)
            progress.update()
            if step % self.density_log_interval == 0 or step == self.density_steps:
                n = (step - 1) % self.density_log_interval + 1
                means = (sums / n).tolist()
                sums.zero_()
                self._check_finite(means, "density pretraining", step, "lower density_learning_rate")
                self.logger.record("density/expert_elbo_loss", means[0])
                self.logger.record("density/expert_ade_term", means[1])
                self.logger.record("density/suboptimal_elbo_loss", means[2])
                self.logger.record("density/steps", step)
                self.logger.record("density/steps_per_s", step / max(time.time() - start, 1e-9))
                self.logger.dump(step=step)
        progress.close()
        self._freeze_estimators()
        self.density_trained = True
        self.density_weights = None

    def _density_step(self, expert_optimizer: th.optim.Optimizer, suboptimal_optimizer: th.optim.Optimizer):
        """One step of each estimator; returns (expert ELBO loss, ADE term, sub-optimal ELBO loss), on device."""
        generator = self._generator
        expert_obs, expert_act = self._sample("expert", self.density_batch_size)
        sub_obs, sub_act = self._sample("suboptimal", self.density_batch_size)
        if self.ade_update == "joint" and self.ade_weight > 0:
            expert_elbo, ade = self._joint_expert_step(expert_optimizer, expert_obs, expert_act, sub_obs, sub_act)
        else:
            expert_elbo, ade = self._separate_expert_steps(expert_optimizer, expert_obs, expert_act, sub_obs, sub_act)
        with self._density_autocast():
            sub_loss = self.suboptimal_density.elbo_loss(sub_obs, sub_act, generator)
        sub_elbo = self._optimizer_step(suboptimal_optimizer, sub_loss)
        return th.stack([expert_elbo, ade.detach(), sub_elbo])

    def _separate_expert_steps(self, optimizer, expert_obs, expert_act, sub_obs, sub_act):
        """Two expert steps: ELBO on this D* batch, then ADE on D^ and a fresh D* batch (``"separate"``) or, as the
        public code's ``imitation_learning.py`` does, on this D* batch again with 10 importance samples
        (``"public"``)."""
        generator = self._generator
        with self._density_autocast():
            expert_loss = self.expert_density.elbo_loss(expert_obs, expert_act, generator)
        expert_elbo = self._optimizer_step(optimizer, expert_loss)
        ade = th.zeros((), device=self.device)
        if self.ade_weight > 0:
            n_samples = self.n_importance_samples
            if self.ade_update == "public":
                n_samples = PUBLIC_ADE_IMPORTANCE_SAMPLES
            else:
                expert_obs, expert_act = self._sample("expert", self.density_batch_size)
            with self._density_autocast():
                ade = adversarial_density_term(
                    self.expert_density, expert_obs, expert_act, sub_obs, sub_act, n_samples, generator
                )
            self._optimizer_step(optimizer, self.ade_weight * ade)
        return expert_elbo, ade

    def _joint_expert_step(self, optimizer, expert_obs, expert_act, sub_obs, sub_act):
        """One step on ``ELBO(D* batch) + lambda * ADE(D^ batch, D* batch)``, from one pass over both batches."""
        with self._density_autocast():
            elbo, log_density = self.expert_density.elbo_loss_and_log_density(
                th.cat([sub_obs, expert_obs]),
                th.cat([sub_act, expert_act]),
                elbo_from=len(sub_obs),
                n_samples=self.n_importance_samples,
                generator=self._generator,
            )
            ade = adversarial_density_term_from_log_density(log_density, len(sub_obs))
        self._optimizer_step(optimizer, elbo + self.ade_weight * ade)
        return elbo.detach(), ade

    def _freeze_estimators(self) -> None:
        """Phases 2 and 3 use the estimators as fixed functions: eval mode, no parameter gradients."""
        for estimator in (self.expert_density, self.suboptimal_density):
            estimator.eval().requires_grad_(False)
            estimator.zero_grad(set_to_none=True)

    def _density_autocast(self) -> th.autocast:
        """bfloat16 autocast of the estimators' matmuls when ``density_precision="bfloat16"`` (else a no-op)."""
        enabled = self.density_precision == "bfloat16"
        return th.autocast(device_type=self.device.type, dtype=th.bfloat16, enabled=enabled)

    @staticmethod
    def _optimizer_step(optimizer: th.optim.Optimizer, loss: th.Tensor) -> th.Tensor:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        return loss.detach()

    def _sample(self, part: str, batch_size: int) -> tuple[th.Tensor, th.Tensor]:
        """A uniform batch of D^ (``"suboptimal"``), D* (``"expert"``) or D (``"all"``), from the model's generator."""
        return self.training_data().sample(part, batch_size, self._generator)

    @staticmethod
    def _check_finite(values: list[float], phase: str, step: int, hint: str) -> None:
        if not np.all(np.isfinite(values)):
            raise FloatingPointError(
                f"Non-finite loss in {phase} at step {step} ({values}). Likely causes: a learning rate too high "
                f"for this data, or extreme values in the data. Try: {hint}."
            )

    # --------------------------------------------------------------- phase 2
    def compute_density_weights(self, progress_bar: bool = False) -> th.Tensor:
        """Phase 2: ``W = log P^(a|s) - log P*(a|s)`` for every sample of D (D^ rows, then D* rows).

        Computed once (the estimators are frozen), in chunks, without gradients. Also logged: the mean weight,
        the share of negative weights, and both means on D^ and D*.

        :param progress_bar: show a progress bar over the rows (both estimators)
        """
        if not self.density_trained:
            raise RuntimeError("The density estimators are not trained: call pretrain_density() first.")
        self.training_data()
        data = self.training_data()
        rows = 2 * len(data)  # each estimator once over D
        with PhaseProgress("phase 2/3: density weight W over D", rows, "rows", progress_bar, self.verbose) as progress:
            weights = self.density_weight(data.observations, data.actions, progress=progress.update)
        if not th.isfinite(weights).all():
            bad = int((~th.isfinite(weights)).sum())
            raise FloatingPointError(
                f"{bad} non-finite density weight(s) in phase 2 (weight computation). Likely cause: diverged "
                "estimators; retrain with a lower density_learning_rate or check the data for extreme values."
            )
        self.density_weights = weights
        self.density_weights_data_hash = self.training_data().hash
        return weights

    def set_density_weights(self, weights: th.Tensor | np.ndarray) -> None:
        """Use precomputed weights ``W`` for all of D (D^ rows, then D* rows), e.g. shared between runs that
        use the same estimators; ``learn`` then skips phase 2.

        :param weights: ``(len(D),)`` finite values, as returned by :meth:`compute_density_weights`
        """
        self.training_data()
        weights = th.as_tensor(weights, dtype=th.float32, device=self.device).reshape(-1)
        expected = len(self.training_data())
        if weights.shape != (expected,):
            raise ValueError(f"density weights have shape {tuple(weights.shape)}, expected ({expected},) = len(D).")
        if not th.isfinite(weights).all():
            raise ValueError("density weights contain NaN or inf: recompute them with compute_density_weights().")
        self.density_weights = weights
        self.density_weights_data_hash = self.training_data().hash

    def density_weight(
        self,
        observations: th.Tensor | np.ndarray,
        actions: th.Tensor | np.ndarray,
        progress: Callable[[int], None] | None = None,
    ) -> th.Tensor:
        """``W(s, a) = log P^(a|s) - log P*(a|s)`` for flat observations and actions (importance-sampled).

        :param progress: called with the number of rows done, after each chunk of each estimator
        """
        obs = th.as_tensor(observations, dtype=th.float32, device=self.device)
        act = th.as_tensor(actions, dtype=th.float32, device=self.device)
        samples, generator = self.n_importance_samples, self._generator
        with self._density_autocast():
            log_suboptimal = chunked_log_density(
                self.suboptimal_density, obs, act, samples, generator=generator, progress=progress
            )
            log_expert = chunked_log_density(
                self.expert_density, obs, act, samples, generator=generator, progress=progress
            )
        return log_suboptimal - log_expert

    def _log_weight_statistics(self, weights: th.Tensor) -> None:
        n_sub = self.training_data().n_suboptimal
        # TensorBoard draws histograms of W on D^ and on D* (the other outputs cannot hold an array)
        text_outputs = ("stdout", "log", "json", "csv")
        self.logger.record("density/weight_on_dataset", weights[:n_sub].cpu(), exclude=text_outputs)
        self.logger.record("density/weight_on_demonstrations", weights[n_sub:].cpu(), exclude=text_outputs)
        self.logger.record("density/weight_mean", weights.mean().item())
        self.logger.record("density/negative_weight_fraction", (weights < 0).float().mean().item())
        self.logger.record("density/weight_mean_on_dataset", weights[:n_sub].mean().item())
        self.logger.record("density/weight_mean_on_demonstrations", weights[n_sub:].mean().item())

    # --------------------------------------------------------------- phase 3
    def learn(
        self: SelfADR,
        total_timesteps: int = 500_000,
        callback: MaybeCallback = None,
        log_interval: int = 1000,
        tb_log_name: str = "ADR",
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfADR:
        """Phase 3: ``total_timesteps`` policy updates of density-weighted regression.

        Pretrains the estimators and computes the weights first if needed. ``num_timesteps`` counts policy
        updates; callbacks get one ``on_step()`` per update (training stops when one returns ``False``).

        :param total_timesteps: number of policy gradient updates
        :param callback: callback(s) called after every update
        :param log_interval: updates between log lines
        :param tb_log_name: TensorBoard run name
        :param reset_num_timesteps: restart the update counter
        :param progress_bar: show a progress bar over updates
        """
        _check_positive("log_interval", log_interval)
        total_timesteps, coefficients, weights = self.setup_policy_phase(
            total_timesteps, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback = self._init_callback(callback, progress_bar)
        callback.on_training_start(locals(), globals())
        try:
            self._policy_updates(total_timesteps, callback, log_interval, coefficients, weights)
        finally:
            callback.on_training_end()
        return self

    # ----------------------------------------------- the policy phase step by step (learn, learn_stacked)
    # ``learn`` runs these around its own loop; ``sb3_adr.stacked.learn_stacked`` runs several models' updates as one
    # batched computation and calls them on each model, so that every model starts, counts, schedules and logs its
    # updates exactly as ``learn`` would, without reaching into SB3's private counters.
    def setup_policy_phase(
        self,
        total_timesteps: int,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "ADR",
        progress_bar: bool = False,
    ) -> tuple[int, th.Tensor, th.Tensor | None]:
        """Everything before the first policy update: the update counter, the logger, the data tensors, phases 1
        and 2 when not done yet; the estimators are frozen from here on (fixed functions of phases 2 and 3).

        :return: the update count to stop at, the per-sample loss coefficients for all of D, and W (or ``None``)
        """
        _check_positive("total_timesteps", total_timesteps)
        self.start_time = time.time_ns()
        if reset_num_timesteps:
            self.num_timesteps = 0
        else:
            total_timesteps += self.num_timesteps
        self._total_timesteps = total_timesteps
        self._num_timesteps_at_start = self.num_timesteps
        if not self._custom_logger:
            self._logger = utils.configure_logger(self.verbose, self.tensorboard_log, tb_log_name, reset_num_timesteps)
        self.training_data()
        objective = get_objective(self.objective)
        if objective.needs_density and not self.density_trained:
            self.pretrain_density(progress_bar)
        if objective.discriminator == "iswbc" and not self.discriminator_trained:
            self.pretrain_discriminator(progress_bar)
        coefficients, weights = self._policy_phase_inputs(progress_bar)
        self._freeze_estimators()  # "max_expert_density" backpropagates through P*, but never into it
        return total_timesteps, coefficients, weights

    def count_policy_update(self) -> None:
        """Count one policy update (``num_timesteps`` and SB3's ``n_updates``), also one run outside ``learn``."""
        self.num_timesteps += 1
        self._n_updates += 1

    def update_policy_learning_rate(self, stop: int) -> float:
        """SB3's learning-rate schedule at the current update count (of ``stop``), applied to the policy optimizer
        and logged; returns the rate, for a trainer that steps another optimizer with it."""
        self._update_current_progress_remaining(self.num_timesteps, stop)
        self._update_learning_rate(self.policy.optimizer)
        return self.policy.optimizer.param_groups[0]["lr"]

    def check_policy_loss(self, mean_loss: float, phase: str = "policy training") -> None:
        """Raise ``FloatingPointError`` (with what to try) when the mean policy loss of a log interval is not finite."""
        self._check_finite([mean_loss], phase, self.num_timesteps, "lower learning_rate")

    def dump_policy_logs(self, means: list[float], has_weights: bool, updates_per_s: float) -> None:
        """Write one log interval of the policy phase: the mean loss, and with W the mean weight and the share of
        negative weights of the batches (``means``, in that order), the counters and the speed."""
        self.logger.record("train/policy_loss", means[0])
        if has_weights:
            self.logger.record("train/weight_mean", means[1])
            self.logger.record("train/negative_weight_fraction", means[2])
        self.logger.record("train/n_updates", self._n_updates)
        self.logger.record("time/updates_per_s", updates_per_s)
        self.logger.record("time/total_timesteps", self.num_timesteps)
        self.logger.dump(step=self.num_timesteps)

    def record_dwbc_statistics(self, mean_on_demonstrations: float, mean_on_dataset: float) -> None:
        """DWBC's ``weight_statistics``: its discriminator's mean output on the D* and the D^ halves of the batches
        of the last log interval (its coefficients change with every batch, so there is no per-sample table)."""
        self._weight_statistics = {
            "discriminator_mean_on_demonstrations": mean_on_demonstrations,
            "discriminator_mean_on_dataset": mean_on_dataset,
        }

    def _policy_data_range(self) -> tuple[int, int]:
        """The rows of the training tensors that policy batches are drawn from (D, or D* only)."""
        return self.training_data().rows("expert" if self.policy_data == "demonstrations" else "all")

    def policy_batch_index(self) -> th.Tensor:
        """The rows of one policy batch, drawn from the model's own generator (also by ``learn_stacked``):
        ``batch_size`` rows of the policy data, or for two-part objectives ``batch_size`` rows of D* followed by
        ``batch_size`` rows of D^."""
        data, generator = self.training_data(), self._generator
        if get_objective(self.objective).batch == "two_part":
            expert = data.index("expert", self.batch_size, generator)
            return th.cat([expert, data.index("suboptimal", self.batch_size, generator)])
        low, high = self._policy_data_range()
        return th.randint(low, high, (self.batch_size,), device=self.device, generator=generator)

    def _policy_phase_inputs(self, progress_bar: bool = False) -> tuple[th.Tensor, th.Tensor | None]:
        """Per-sample loss coefficients for all of D, and W (``None`` when the objective has none)."""
        data = self.training_data()
        n_all = len(data)
        weights = None
        if self.density_weights is not None and self.density_weights.shape != (n_all,):
            warnings.warn(
                f"The saved density weights are for {len(self.density_weights)} samples, D has {n_all}: recomputing."
            )
            self.density_weights = None
        elif self.density_weights is not None and self.density_weights_data_hash not in (None, data.hash):
            warnings.warn(
                "The saved density weights were computed on other data than D (another dataset, demonstrations or "
                "n_demos, or data remade under the same id): recomputing them with the estimators."
            )
            self.density_weights = None
        objective = get_objective(self.objective)
        if objective.uses_weights:
            weights = self.density_weights
            if weights is None:
                weights = self.compute_density_weights(progress_bar)
            weights = weights.to(self.device)  # W assigned directly (e.g. from a CPU file) may be elsewhere
            self._log_weight_statistics(weights)
        if objective.discriminator == "iswbc":
            coefficients = self.discriminator.weights(self._discriminator_inputs(data.observations, data.actions))
        else:
            coefficients = sample_coefficients(
                self.objective,
                weights,
                n_all,
                self.weight_temperature,
                self.max_weight,
                n_suboptimal=data.n_suboptimal,
                auxiliary_weight=self.auxiliary_weight,
            )
        coefficients = coefficients.to(self.device)
        if objective.discriminator != "dwbc":  # DWBC's coefficients change with every batch
            self._weight_statistics = self._coefficient_statistics(coefficients, weights)
            for key, value in self._weight_statistics.items():
                self.logger.record(f"density/{key}", value)
        return coefficients, weights

    def codebook_usage(self) -> dict[str, dict[str, dict[str, float]]]:
        """How many codes each VQ-VAE estimator uses on D* and on D^ (``sb3_adr.density.codebook_usage``):
        ``{"expert" | "suboptimal": {"demonstrations" | "dataset": {"codes_used", "top_code_share", "perplexity",
        "codebook_size"}}}``. Trains the estimators if needed; refused for ``density_estimator="vae"``."""
        if self.density_estimator != "vqvae":
            raise ValueError(f"codebook_usage needs density_estimator='vqvae', not {self.density_estimator!r}.")
        if not self.density_trained:
            self.pretrain_density()
        data = self.training_data()
        parts = {"demonstrations": data.rows("expert"), "dataset": data.rows("suboptimal")}
        return {
            role: {
                part: codebook_usage(estimator, data.observations[low:high], data.actions[low:high])
                for part, (low, high) in parts.items()
            }
            for role, estimator in (("expert", self.expert_density), ("suboptimal", self.suboptimal_density))
        }

    def weight_table(self) -> dict[str, np.ndarray]:
        """Every transition of D with its weights: which dataset and episode it comes from, and what the objective
        makes of it. Columns (one row per transition, D^ rows then D* rows, as ``training_data``):

        - ``source``: ``"dataset"`` (D^) or ``"demonstrations"`` (D*); ``episode_id`` (the Minari episode id in
          that dataset), ``step`` (the transition's index in its episode), ``episode_return`` (the episode's
          recorded return, which training never reads: to see how well W ranks episodes by it);
        - ``density_weight``: ``W = log P^(a|s) - log P*(a|s)`` (NaN for objectives without estimators);
        - ``coefficient``: the per-sample multiplier of the squared error in the objective's loss (0 where the
          sample never enters it; NaN for DWBC and Eq. 11, whose multipliers change with every batch).

        ``pandas.DataFrame(model.weight_table())`` gives a table. Trains the estimators / computes W if needed.
        """
        data, objective = self.training_data(), get_objective(self.objective)
        parts = (self._data["suboptimal"], self._data["expert"])
        weights = None
        if self._logger is None:  # phases 1-2 log, as in learn
            self._logger = utils.configure_logger(self.verbose, self.tensorboard_log, "ADR_weights", True)
        if objective.needs_density and not self.density_trained:
            self.pretrain_density()
        if objective.discriminator == "iswbc" and not self.discriminator_trained:
            self.pretrain_discriminator()
        if objective.discriminator == "dwbc" or self.objective == "upper_bound":
            # per batch: DWBC's discriminator moves with the policy; Eq. 11 multiplies by the batch-mean W
            coefficients = np.full(len(data), np.nan)
            if objective.uses_weights:
                weights = self.density_weights if self.density_weights is not None else self.compute_density_weights()
        else:
            coefficient_tensor, weights = self._policy_phase_inputs()
            coefficients = coefficient_tensor.cpu().numpy().astype(np.float64)
            if self.policy_data == "demonstrations":
                coefficients[: data.n_suboptimal] = 0.0  # BC on D*: D^ never enters the loss
        lengths = [part.episode_lengths for part in parts]
        return {
            "source": np.repeat(["dataset", "demonstrations"], [len(part) for part in parts]),
            "episode_id": np.concatenate([np.repeat(_ids(part), part.episode_lengths) for part in parts]),
            "step": np.concatenate([np.arange(n) for part_lengths in lengths for n in part_lengths]),
            "episode_return": np.concatenate([np.repeat(p.episode_returns, p.episode_lengths) for p in parts]),
            "density_weight": np.full(len(data), np.nan) if weights is None else weights.cpu().numpy(),
            "coefficient": coefficients,
        }

    def _coefficient_statistics(self, coefficients: th.Tensor, weights: th.Tensor | None) -> dict[str, float]:
        if self.policy_data == "demonstrations":  # BC on D*: every coefficient is on D*
            coefficients = coefficients.clone()
            coefficients[: self.training_data().n_suboptimal] = 0.0
        elif self.objective == "upper_bound":  # Eq. 11 weighs every sample of a batch alike
            coefficients = th.ones_like(coefficients)
        return weight_statistics(self.objective, coefficients, weights, self.training_data().n_suboptimal)

    def weight_statistics(self) -> dict[str, float]:
        """How the last ``learn`` weighed the data: the mean W on D^ and on D* (objectives that use W), the share
        of the loss's weight on D* and the effective sample fraction (``sb3_adr.objectives.weight_statistics``).
        For DWBC, the means over its last ``log_interval`` updates. Empty before ``learn``; saved with the model,
        so a loaded model (a resumed checkpoint) reports those of the training that made it."""
        return dict(self._weight_statistics)

    def _policy_updates(
        self,
        total_timesteps: int,
        callback: BaseCallback,
        log_interval: int,
        coefficients: th.Tensor,
        weights: th.Tensor | None,
    ) -> None:
        """The hot loop: no host sync except every ``log_interval`` updates."""
        self.policy.set_training_mode(True)
        optimizer = self.policy.optimizer
        objective = get_objective(self.objective)
        data = self.training_data()
        sums = th.zeros(3, device=self.device)
        negative_fraction = None if weights is None else (weights < 0).float()
        self.update_policy_learning_rate(total_timesteps)
        interval_start, interval_updates = time.time(), 0
        progress = PhaseProgress(
            f"phase 3/3: policy updates ({self.objective})",
            total_timesteps - self.num_timesteps,
            "updates",
            bar=False,  # the bar is SB3's ProgressBarCallback, which callbacks expect
            verbose=self.verbose,
        )
        while self.num_timesteps < total_timesteps:
            progress.update()
            index = self.policy_batch_index()
            obs, actions = data.observations[index], data.actions[index]
            predicted = self.policy(obs)
            if objective.loss is None:  # "max_expert_density"
                with self._density_autocast():  # the estimator's matmuls, as in phases 1 and 2
                    log_density = self.expert_density.log_density(
                        obs, predicted, self.n_importance_samples, self._generator
                    )
                loss = max_expert_density_loss(log_density)
            else:
                squared_errors = (predicted - actions).pow(2).sum(-1)
                if objective.discriminator == "dwbc":
                    batch_coefficients = self._dwbc_step(obs, actions, predicted, sums)
                else:
                    batch_coefficients = coefficients[index]
                loss = objective.loss(squared_errors, batch_coefficients)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            sums[0] += loss.detach()
            if weights is not None:  # on-device sums, read back only at log intervals
                batch_weights = weights[index]
                sums[1] += batch_weights.mean()
                sums[2] += negative_fraction[index].mean()
            self.count_policy_update()
            interval_updates += 1
            callback.update_locals(locals())
            if not callback.on_step():
                break
            if self.num_timesteps % log_interval == 0 or self.num_timesteps == total_timesteps:
                means = (sums / interval_updates).tolist()
                self.check_policy_loss(means[0])
                self.dump_policy_logs(means, weights is not None, interval_updates / (time.time() - interval_start))
                if objective.discriminator == "dwbc":
                    self.record_dwbc_statistics(means[1], means[2])
                sums.zero_()
                interval_start, interval_updates = time.time(), 0
                self.update_policy_learning_rate(total_timesteps)
        self.policy.set_training_mode(False)

    def _discriminator_inputs(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``(s, a)`` as the discriminators see them: observations normalised as the policy's, actions in [-1, 1]."""
        policy = self.policy
        if policy.normalize_observations:
            observations = (observations - policy.obs_mean) / policy.obs_std
        return th.cat([observations, (actions - policy.action_bias) / policy.action_scale], -1)

    def _dwbc_step(self, obs: th.Tensor, actions: th.Tensor, predicted: th.Tensor, sums: th.Tensor) -> th.Tensor:
        """One step of DWBC's discriminator on this batch (D* half, D^ half; ``dwbc_step``); returns the policy
        loss's coefficients (``sums[1:]`` gather the mean outputs on the two halves)."""
        policy = self.policy
        coefficients, on_demonstrations, on_dataset = dwbc_step(
            self.discriminator,
            self.discriminator_optimizer,
            self._discriminator_inputs(obs, actions),
            (predicted.detach() - policy.action_bias) / policy.action_scale,
            (actions - policy.action_bias) / policy.action_scale,
        )
        sums[1] += on_demonstrations
        sums[2] += on_dataset
        return coefficients

    def pretrain_discriminator(self, progress_bar: bool = False) -> None:
        """Phase 1 of ISW-BC: ``density_steps`` steps of its discriminator (D* against D = D^ u D*, batches of
        ``density_batch_size``), then frozen; phase 3 weighs every sample of D by ``c / (1 - c)``."""
        if get_objective(self.objective).discriminator != "iswbc":
            raise RuntimeError(f"objective={self.objective!r} has no pretrained discriminator (only 'iswbc').")
        self.training_data()
        if self._logger is None:
            self._logger = utils.configure_logger(self.verbose, self.tensorboard_log, "ADR_discriminator", True)
        self.discriminator.train().requires_grad_(True)
        total = th.zeros((), device=self.device)
        progress = PhaseProgress(
            "phase 1/3: ISW-BC discriminator", self.density_steps, "steps", progress_bar, self.verbose
        )
        for step in range(1, self.density_steps + 1):
            progress.update()
            expert = self._discriminator_inputs(*self._sample("expert", self.density_batch_size))
            union = self._discriminator_inputs(*self._sample("all", self.density_batch_size))
            loss = self.discriminator.loss(expert, union, self._generator)
            total += self._optimizer_step(self.discriminator_optimizer, loss)
            if step % self.density_log_interval == 0 or step == self.density_steps:
                mean = (total / ((step - 1) % self.density_log_interval + 1)).item()
                total.zero_()
                self._check_finite([mean], "discriminator pretraining", step, "lower the learning rate")
                self.logger.record("discriminator/loss", mean)
                self.logger.record("discriminator/steps", step)
                self.logger.dump(step=step)
        progress.close()
        self.discriminator.eval().requires_grad_(False)
        self.discriminator_trained = True

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        """SB3's, plus plain functions allowed inside lists; the progress bar counts policy updates."""
        if isinstance(callback, list):
            callback = CallbackList([c if isinstance(c, BaseCallback) else ConvertCallback(c) for c in callback])
        if not isinstance(callback, BaseCallback):
            callback = ConvertCallback(callback)
        if progress_bar:
            callback = CallbackList([callback, _UpdateProgressBar()])
        callback.init_callback(self)
        return callback

    # ------------------------------------------------------------ inference
    def predict(
        self,
        observation: np.ndarray | dict[str, Any],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for one observation or a batch, with SB3's semantics (the policy is deterministic).

        Accepts the env's own observations: flat arrays, or (nested) dicts for Dict observation spaces. Warns
        once when the model has neither been trained nor been given parameters: its actions are then those of a
        freshly initialised network.
        """
        if self.num_timesteps == 0 and not self._parameters_set and not self._warned_untrained:
            self._warned_untrained = True
            warnings.warn(
                "predict() on an ADR model that has not been trained (learn) or loaded (ADR.load, set_parameters): "
                "these are the actions of an untrained policy.",
                stacklevel=2,
            )
        return self.policy.predict(self._flat_observation(observation), state, episode_start, deterministic)

    def _flat_observation(self, observation: Any) -> np.ndarray:
        space = self.dataset_observation_space or self.observation_space
        if isinstance(observation, dict):
            if not isinstance(space, spaces.Dict):
                raise ValueError(f"Got a dict observation, but the model's observation space is {space}.")
            batched = _is_batched_dict(observation, space)
            batch = observation if batched else _add_batch_axis(observation)
            flat = flatten_batch(space, batch)
            return flat if batched else flat[0]
        array = np.asarray(observation)
        if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
            raise TypeError(f"Observation must be numeric, got dtype {array.dtype}. Pass a float array.")
        flat_dim = int(np.prod(self.observation_space.shape))
        original_shape = tuple(space.shape) if isinstance(space, spaces.Box) else (flat_dim,)
        if array.shape == original_shape or array.shape == (flat_dim,):
            return array.reshape(flat_dim)
        if array.shape[1:] == original_shape or array.shape[1:] == (flat_dim,):
            return array.reshape(len(array), flat_dim)
        raise ValueError(
            f"Observation has shape {array.shape}, expected {original_shape} for one observation or "
            f"(n, {', '.join(map(str, original_shape))}) for a batch."
        )

    # ---------------------------------------------------------- save / load
    def save(self, path: str | Path | IO[bytes], exclude: Any = None, include: Any = None) -> None:
        """Save to a zip; nothing in it needs pickle. A path is written atomically (a temporary file renamed into
        place); a writable binary file object (e.g. ``io.BytesIO``), as SB3 accepts, is written directly.

        The file always holds the same entries: the policy and its optimizer, the estimators once trained, W,
        the random-generator state, and the hyperparameters, learning rate, policy kwargs, counters and spaces
        as JSON. The env, the logger, the data and whatever else SB3 saves (replay buffer, ...) are never saved:
        ``exclude`` of those is a no-op, as in SB3, so code that always passes ``exclude=["env"]`` works.
        Excluding what the file holds, or including anything, is refused: a policy-only file is
        ``model.policy.save(path)``.
        """
        _check_save_names(exclude, include)
        serialization.save_model(self, path)

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfADR],
        path: str | Path | IO[bytes],
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        custom_objects: dict[str, Any] | None = None,
        print_system_info: bool = False,
        force_reset: bool = True,
        **kwargs: Any,
    ) -> SelfADR:
        """Load a model saved by ``save``; no code from the file is executed (no unpickling).

        :param path: the zip file (``.zip`` is added when missing), or a binary file object
        :param env: env to attach (optional: not needed to predict)
        :param device: device to load onto
        :param custom_objects: saved attributes to replace, as in SB3: each value is used instead of the file's,
            which is then not read (e.g. ``{"learning_rate": 1e-3}``, ``{"batch_size": 256}``; a rate of ``0.0``,
            which rl-baselines3-zoo's enjoy.py passes, freezes the policy, though ``ADR()`` refuses it). As in SB3,
            names the file does not store are ignored, with a warning that lists those it does; ``lr_schedule`` is
            ignored silently, also without ``learning_rate`` (ADR derives the schedule from ``learning_rate``,
            which is what to replace). ``density_trained``, ``density_from`` and ``density_weights`` are
            refused, here and as keyword arguments: the file's estimators and W are loaded after them, and the
            error says what to call after loading instead. A new ``seed`` reseeds the model's random generator
            (otherwise its saved state is restored, so training continues exactly).
        :param print_system_info: print this machine's system info, then the one saved in the file (or the SB3
            and PyTorch versions it records, if it holds none), once the file is known to be an ADR model file
        :param force_reset: accepted for SB3 compatibility, no effect: SB3 uses it to reset the env before the
            next ``learn``, but ADR learns from its datasets and never steps the env while learning
        :param kwargs: attributes to set after loading, over ``custom_objects`` too (e.g. ``dataset=`` to
            continue learning elsewhere)
        """
        return serialization.load_model(
            cls,
            path,
            env=env,
            device=device,
            overrides=kwargs,
            custom_objects=custom_objects,
            print_system_info=print_system_info,
        )

    def set_parameters(self, load_path_or_dict: Any, exact_match: bool = True, device: th.device | str = "auto"):
        """Load parameters from a dict (``get_parameters``) or from a file saved by ``save`` (whose record of a
        trained ISW-BC discriminator comes with it; a dict cannot say, so the flag is left as it is)."""
        if not isinstance(load_path_or_dict, dict):
            discriminator_trained = serialization.read_saved_state(load_path_or_dict).get("discriminator_trained")
            load_path_or_dict = serialization.read_parameters(load_path_or_dict, device=device)
            if "discriminator" in load_path_or_dict and discriminator_trained is not None:
                self.discriminator_trained = bool(discriminator_trained)
        if "expert_density" in load_path_or_dict and "suboptimal_density" in load_path_or_dict:
            self.density_trained = True  # trained estimators come with the parameters
        super().set_parameters(load_path_or_dict, exact_match=exact_match, device=device)
        self._parameters_set = True
        self.density_weights = None

    def save_density(self, path: str | Path) -> None:
        """Save both trained estimators (for ``density_from=``, so ablations can share them)."""
        if not self.density_trained:
            raise RuntimeError("The density estimators are not trained yet: call pretrain_density() first.")
        density_file.save_density(self, path)

    def load_density(self, path: str | Path) -> None:
        """Load estimators saved by ``save_density`` (their configuration must match this model)."""
        self._load_density(path, f"load_density({str(path)!r})")

    def _load_density(self, path: str | Path, label: str) -> None:
        """Shared by ``density_from=`` and ``load_density``; ``label`` names, in errors, what the user passed."""
        density_file.load_density(self, path, label)
        self.density_trained = True
        self.density_weights = None


def _ids(part: TransitionSet) -> np.ndarray:
    """The episode ids of a set of episodes (their order when the set does not record them)."""
    return part.episode_ids if part.episode_ids is not None else np.arange(len(part.episode_lengths))


def _resolve_with_advice(dataset: MinariDataset | str, role: str, download: bool) -> MinariDataset:
    """``resolve_dataset``; a missing dataset's error names what this machine offers instead (embedded datasets,
    ``datasets make`` with the shipped behaviour runs, ``minari download`` with a real id), without the chained
    traceback of an expected condition."""
    try:
        return resolve_dataset(dataset, role, download)
    except DatasetNotFoundError as error:
        raise error.with_advice(advice_for(error)) from None


def _check_save_names(exclude: Any, include: Any) -> None:
    """Refuse ``exclude`` names the file holds (ADR would have to leave them out) and any ``include``."""
    excluded = [name for name in _names(exclude) if name in serialization.SAVED_NAMES]
    included = _names(include)
    holds = (
        "an ADR file always holds the policy and its optimizer, the trained estimators, the density weights W, the "
        "RNG state and the JSON hyperparameters, learning rate, policy kwargs, counters and spaces"
    )
    if excluded:
        raise ValueError(
            f"ADR.save(exclude={excluded}) is not supported: {holds}; only names it never saves (env, logger, "
            "replay_buffer, ...) can be excluded, as no-ops. For a policy-only file use model.policy.save(path) and "
            "sb3_adr.policies.ADRPolicy.load(path)."
        )
    if included:
        raise ValueError(
            f"ADR.save(include={included}) is not supported: nothing can be added to an ADR file ({holds}; the env, "
            "logger and data are never saved). For a policy-only file use model.policy.save(path)."
        )


def _names(value: Any) -> list[str]:
    """SB3's ``exclude`` / ``include``: one name, or an iterable of names (``None`` for none)."""
    return [value] if isinstance(value, str) else list(dict.fromkeys(value or []))


def _env_id(env: gym.Env | VecEnv | None) -> str | None:
    if env is None:
        return None
    if isinstance(env, VecEnv):
        specs = env.get_attr("spec")
        return specs[0].id if specs and specs[0] is not None else None
    return env.spec.id if env.spec is not None else None


def _is_batched_dict(observation: dict, space: spaces.Dict) -> bool:
    key, subspace = next(iter(space.spaces.items()))
    value = observation[key]
    if isinstance(subspace, spaces.Dict):
        return _is_batched_dict(value, subspace)
    return np.asarray(value).ndim == len(subspace.shape) + 1


def _add_batch_axis(observation: Any) -> Any:
    if isinstance(observation, dict):
        return {key: _add_batch_axis(value) for key, value in observation.items()}
    return np.asarray(observation)[None]
