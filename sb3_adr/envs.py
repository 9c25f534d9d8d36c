"""Making the envs of the paper (Gym-MuJoCo, Adroit, Kitchen) by id."""

from __future__ import annotations

import gymnasium as gym

_ROBOTICS_REGISTERED = False


def register_robotics_envs() -> None:
    """Register gymnasium-robotics envs (Adroit, FrankaKitchen) once; a no-op without the package."""
    global _ROBOTICS_REGISTERED
    if _ROBOTICS_REGISTERED:
        return
    try:
        import gymnasium_robotics
    except ImportError:  # pragma: no cover - it is a dependency
        return
    gym.register_envs(gymnasium_robotics)
    _ROBOTICS_REGISTERED = True


def make_env(env_id: str, **kwargs) -> gym.Env:
    """``gym.make(env_id)`` that also knows the gymnasium-robotics envs; errors name the id."""
    if env_id.startswith(("Adroit", "FrankaKitchen")) or env_id not in gym.registry:
        register_robotics_envs()
    if env_id not in gym.registry:
        raise ValueError(
            f"Unknown env id {env_id!r}. Check the spelling and version (e.g. 'Hopper-v5', 'AdroitHandDoor-v1', "
            "'FrankaKitchen-v1')."
        )
    return gym.make(env_id, **kwargs)
