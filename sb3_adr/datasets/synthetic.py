"""Small SYNTHETIC Minari datasets for Adroit (door) and FrankaKitchen, from scripted and noisy controllers.

These are NOT the D4RL human / cloned / expert datasets (which cannot be downloaded here): they are stand-ins so
that the Adroit / Kitchen code paths (Dict observations, ``info["success"]``, 1-demonstration setups) can run
offline. Their ids live under ``synthetic/`` so that nobody mistakes them for the real data:

- ``synthetic/door/{scripted,noisy,random}-v0`` (AdroitHandDoor-v1): a Jacobian reach-grasp-pull controller
  reading the simulator state; ``noisy`` adds Gaussian action noise; ``random`` = uniform actions.
- ``synthetic/kitchen/{scripted,noisy,random}-v0`` (FrankaKitchen-v1 with the D4RL tasks microwave, kettle, light
  switch, slide cabinet): a Jacobian end-effector controller that pushes the light switch and opens the slide
  cabinet (2 of the 4 tasks at best), then holds still; ``noisy`` / ``random`` as above.

The controllers use privileged simulator state (site positions, Jacobians), not the observations. The measured
returns and success rates go into each dataset's description.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from sb3_adr.datasets.rollout import collect_episodes, episode_returns, evaluate_returns, make_env
from sb3_adr.datasets.writer import dataset_exists, refuse_existing, write_dataset

KITCHEN_TASKS = ["microwave", "kettle", "light switch", "slide cabinet"]
SYNTHETIC_KINDS = ("scripted", "noisy", "random")
# Reference scores of D4RL (measured on the v2 envs), kept for comparability with published normalised scores.
D4RL_REF_SCORES = {"door": (-56.51, 2880.57), "kitchen": (0.0, 4.0)}


class ScriptedPolicy:
    """Base class of the scripted controllers: ``obs -> action``, reset at each episode, optional noise.

    :param env: the environment the controller reads (its ``unwrapped`` MuJoCo model and data)
    :param noise: std of Gaussian noise added to the actions (then clipped to the action bounds)
    :param seed: seed of the noise
    """

    def __init__(self, env: gym.Env, noise: float = 0.0, seed: int = 0):
        import mujoco

        self.mujoco = mujoco
        self.env = env
        self.sim = env.unwrapped
        self.model = self.sim.model
        self.data = self.sim.data
        self.noise = float(noise)
        self.rng = np.random.default_rng(seed)
        self.low = env.action_space.low
        self.high = env.action_space.high
        self.phase = 0
        self.phase_steps = 0

    def reset(self) -> None:
        """Start a new episode (called by the rollout loop after ``env.reset``)."""
        self.phase = 0
        self.phase_steps = 0

    def site_id(self, name: str) -> int:
        site = self.mujoco.mj_name2id(self.model, self.mujoco.mjtObj.mjOBJ_SITE, name)
        if site < 0:
            raise ValueError(f"No site {name!r} in the model of {self.env.spec.id if self.env.spec else self.env}")
        return site

    def site_jacobian(self, site: int, dofs: Sequence[int]) -> np.ndarray:
        jacobian = np.zeros((3, self.model.nv))
        self.mujoco.mj_jacSite(self.model, self.data, jacobian, None, site)
        return jacobian[:, list(dofs)]

    @staticmethod
    def damped_step(jacobian: np.ndarray, error: np.ndarray, damping: float) -> np.ndarray:
        """Damped least-squares joint step that moves a site by ``error``."""
        return jacobian.T @ np.linalg.solve(jacobian @ jacobian.T + damping * np.eye(3), error)

    def control(self) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, _obs: Any) -> np.ndarray:
        action = self.control()
        self.phase_steps += 1
        if self.noise > 0:
            action = action + self.noise * self.rng.standard_normal(action.shape)
        return np.clip(action, self.low, self.high).astype(self.env.action_space.dtype)

    def next_phase(self, last: int) -> None:
        if self.phase < last:
            self.phase += 1
            self.phase_steps = 0


class KitchenScriptedPolicy(ScriptedPolicy):
    """FrankaKitchen-v1: push the light switch left, then slide the cabinet door right (joint-velocity actions)."""

    # (site, offset of the end-effector target from the site, steps allowed in the phase)
    PLAN = (
        ("light_site", (0.12, -0.12, 0.05), 40),
        ("light_site", (0.12, 0.0, 0.05), 40),
        ("light_site", (-0.5, 0.0, 0.05), 40),
        ("slide_site", (-0.15, -0.15, 0.0), 40),
        ("slide_site", (-0.15, 0.0, 0.0), 40),
        ("slide_site", (0.5, 0.0, 0.0), 10_000),
    )

    def __init__(self, env: gym.Env, noise: float = 0.0, seed: int = 0, gain: float = 15.0):
        super().__init__(env, noise, seed)
        self.gain = gain
        self.end_effector = self.site_id("end_effector")
        self.sites = [self.site_id(site) for site, _, _ in self.PLAN]
        self.arm_dofs = list(range(7))

    def control(self) -> np.ndarray:
        _, offset, budget = self.PLAN[self.phase]
        target = self.data.site_xpos[self.sites[self.phase]] + np.asarray(offset)
        error = target - self.data.site_xpos[self.end_effector]
        if np.linalg.norm(error) < 0.05 or self.phase_steps >= budget:
            self.next_phase(len(self.PLAN) - 1)
        jacobian = self.site_jacobian(self.end_effector, self.arm_dofs)
        action = np.zeros(self.env.action_space.shape)
        action[:7] = self.damped_step(jacobian, self.gain * error, 1e-3)
        return action


class DoorScriptedPolicy(ScriptedPolicy):
    """AdroitHandDoor-v1: move the palm to the handle, close the fingers, pull back (position-target actions)."""

    FLEX_JOINTS = (7, 8, 9, 11, 12, 13, 15, 16, 17, 20, 21, 22)
    THUMB_JOINT = 24
    ARM_DOFS = (0, 1, 2, 3)
    # (palm target offset from the handle, grip 0..1, steps allowed in the phase)
    PLAN = (((0.0, -0.05, 0.0), 0.0, 60), ((0.0, -0.02, 0.0), 1.0, 25), ((0.0, -0.35, -0.05), 1.0, 10_000))

    def __init__(self, env: gym.Env, noise: float = 0.0, seed: int = 0):
        super().__init__(env, noise, seed)
        self.command = np.zeros(len(self.sim.act_mean))

    def reset(self) -> None:
        super().reset()
        self.command = self.data.qpos[: len(self.command)].copy()

    def control(self) -> np.ndarray:
        offset, grip, budget = self.PLAN[self.phase]
        if self.phase_steps >= budget:
            self.next_phase(len(self.PLAN) - 1)
        target = self.data.site_xpos[self.sim.handle_site_id] + np.asarray(offset)
        error = target - self.data.site_xpos[self.sim.grasp_site_id]
        jacobian = self.site_jacobian(self.sim.grasp_site_id, self.ARM_DOFS)
        step = np.clip(0.5 * self.damped_step(jacobian, error, 1e-4), -0.05, 0.05)
        arm = list(self.ARM_DOFS)
        ranges = self.model.jnt_range[arm]
        self.command[arm] = np.clip(self.command[arm] + step, ranges[:, 0], ranges[:, 1])
        self.command[list(self.FLEX_JOINTS)] = 1.6 * grip
        self.command[self.THUMB_JOINT] = 1.2 * grip
        return (self.command - self.sim.act_mean) / self.sim.act_rng


SYNTHETIC_ENVS: dict[str, dict[str, Any]] = {
    "AdroitHandDoor-v1": {
        "name": "door",
        "policy": DoorScriptedPolicy,
        "env_kwargs": {},
        "info_keys": ("success",),
        "episodes": 25,
        "noise": 0.3,
    },
    "FrankaKitchen-v1": {
        "name": "kitchen",
        "policy": KitchenScriptedPolicy,
        "env_kwargs": {"tasks_to_complete": KITCHEN_TASKS},
        "info_keys": (),
        "episodes": 10,
        "noise": 0.3,
    },
}


def _config(env_id: str) -> dict[str, Any]:
    if env_id not in SYNTHETIC_ENVS:
        raise ValueError(
            f"No synthetic dataset maker for {env_id!r}; choose from {', '.join(SYNTHETIC_ENVS)} "
            "(pen / hammer / relocate have no scripted controller yet)"
        )
    return SYNTHETIC_ENVS[env_id]


def _success_rate(episodes: Sequence[Any]) -> float | None:
    if not episodes or not episodes[0].infos or "success" not in episodes[0].infos:
        return None
    return float(np.mean([np.any(episode.infos["success"]) for episode in episodes]))


def _describe(env_id: str, kind: str, config: dict, episodes: list, noise: float, ref: dict) -> str:
    returns = episode_returns(episodes)
    success = _success_rate(episodes)
    controller = (config["policy"].__doc__ or "").strip().splitlines()[0]
    what = {
        "scripted": f"the scripted controller ({controller})",
        "noisy": f"the scripted controller plus Gaussian action noise of std {noise}",
        "random": "uniformly random actions",
    }[kind]
    text = (
        f"SYNTHETIC sb3-adr dataset, NOT the D4RL human/cloned/expert data: {env_id} "
        f"({config['env_kwargs'] or 'default kwargs'}), {kind} = {what}. The controller reads privileged simulator "
        f"state (site positions, Jacobians). {len(episodes)} full episodes, mean return {np.mean(returns):.2f} "
        f"(std {np.std(returns):.2f})"
    )
    if success is not None:
        text += f", success rate {success:.2f}"
    return text + (
        f". ref_min_score {ref['min']:.2f} / ref_max_score {ref['max']:.2f} = {ref['how']}."
        f" Measured on these envs over {ref['episodes']} episodes: random {ref['random']:.2f}, "
        f"scripted {ref['scripted']:.2f}."
    )


def make_synthetic_datasets(
    env_id: str,
    *,
    episodes: int | None = None,
    prefix: str = "synthetic",
    seed: int = 0,
    force: bool = False,
    noise: float | None = None,
    ref_episodes: int = 10,
    kinds: Sequence[str] = SYNTHETIC_KINDS,
    progress: bool = False,
) -> dict[str, str]:
    """Make ``<prefix>/<door|kitchen>/{scripted,noisy,random}-v0`` for AdroitHandDoor-v1 or FrankaKitchen-v1.

    Reference scores are D4RL's (door: -56.51 / 2880.57, kitchen: 0 / 4) so normalised scores read like the
    literature's; the returns of the random and scripted policies measured here go into the description.

    :param env_id: ``"AdroitHandDoor-v1"`` or ``"FrankaKitchen-v1"``
    :param episodes: episodes per dataset (default 25 for door, 10 for kitchen)
    :param prefix: namespace of the ids (keep ``synthetic`` so that nobody mistakes them for D4RL data)
    :param seed: base seed of the resets and the noise
    :param force: overwrite existing datasets
    :param noise: std of the Gaussian action noise of ``noisy`` (default 0.3)
    :param ref_episodes: episodes behind the measured random / scripted returns in the description
    :param kinds: which datasets to make
    :param progress: progress bars
    :return: ``{kind: dataset_id}``
    """
    config = _config(env_id)
    unknown = sorted(set(kinds) - set(SYNTHETIC_KINDS))
    if unknown:
        raise ValueError(f"Unknown synthetic dataset kind(s) {unknown}; choose from {', '.join(SYNTHETIC_KINDS)}")
    episodes = int(episodes or config["episodes"])
    noise = float(config["noise"] if noise is None else noise)
    if noise < 0:
        raise ValueError(f"--noise (noise) must be >= 0 (a standard deviation), got {noise}")
    ids = {kind: f"{prefix.strip('/')}/{config['name']}/{kind}-v0" for kind in kinds}
    refuse_existing(list(ids.values()), force, other_ids="--prefix")
    env = make_env(env_id, **config["env_kwargs"])
    ref_min, ref_max = D4RL_REF_SCORES[config["name"]]
    ref = {
        "min": ref_min,
        "max": ref_max,
        "how": "D4RL's reference scores for this task (random / expert policy, measured on the D4RL v2 envs)",
        "episodes": ref_episodes,
        "random": float(np.mean(evaluate_returns(env, None, ref_episodes, seed=seed + 1_000_000))),
        "scripted": float(
            np.mean(evaluate_returns(env, config["policy"](env, 0.0, seed), ref_episodes, seed=seed + 2_000_000))
        ),
    }
    policies = {
        "scripted": config["policy"](env, 0.0, seed),
        "noisy": config["policy"](env, noise, seed + 1),
        "random": None,
    }
    offsets = {"scripted": 3_000_000, "noisy": 4_000_000, "random": 5_000_000}
    for kind in kinds:
        data = collect_episodes(
            env,
            policies[kind],
            n_episodes=episodes,
            seed=seed + offsets[kind],
            info_keys=config["info_keys"],
            progress=progress,
            desc=f"{config['name']} {kind}",
        )
        write_dataset(
            ids[kind],
            data,
            env_id=env,
            ref_min_score=ref["min"],
            ref_max_score=ref["max"],
            num_episodes_average_score=100,
            description=_describe(env_id, kind, config, data, noise, ref),
            algorithm_name="random" if kind == "random" else f"scripted {config['policy'].__name__}",
            force=force,
            progress=progress,
        )
    return ids


TARGET_REACH_REFERENCE = (-58.8, -4.5)  # about a random policy's and the expert's mean return (50 seeded episodes)
TARGET_REACH_PREFIX = "synthetic/reach"  # default namespace of the TargetReach ids (data.py names it in advice)


def make_target_reach_datasets(prefix: str = TARGET_REACH_PREFIX, force: bool = False) -> tuple[str, str]:
    """The TargetReach task with a known expert (``sb3_adr.envs.TargetReachEnv``), for learning checks.

    ``<prefix>/mixed-v0`` (D^) = 10 expert + 40 uniformly random episodes; ``<prefix>/expert-v0`` = 20 expert
    episodes. Existing ids are kept unless ``force``.

    :return: (dataset id, demonstrations id)
    """
    from sb3_adr.envs import TARGET_REACH_ID, TargetReachEnv

    mixed, expert = f"{prefix}/mixed-v0", f"{prefix}/expert-v0"
    low, high = TARGET_REACH_REFERENCE
    if force or not dataset_exists(mixed):
        episodes = collect_episodes(TARGET_REACH_ID, TargetReachEnv.expert_action, n_episodes=10, seed=0)
        episodes += collect_episodes(TARGET_REACH_ID, None, n_episodes=40, seed=1)
        write_dataset(
            mixed,
            episodes,
            env_id=TARGET_REACH_ID,
            ref_min_score=low,
            ref_max_score=high,
            force=force,
            description="TargetReach: 10 expert + 40 uniformly random episodes (synthetic).",
        )
    if force or not dataset_exists(expert):
        episodes = collect_episodes(TARGET_REACH_ID, TargetReachEnv.expert_action, n_episodes=20, seed=2)
        write_dataset(
            expert,
            episodes,
            env_id=TARGET_REACH_ID,
            ref_min_score=low,
            ref_max_score=high,
            force=force,
            description="TargetReach: 20 expert episodes (synthetic).",
        )
    return mixed, expert
