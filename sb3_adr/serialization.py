"""Saving and loading ADR models without pickle.

SB3's zip format stores some objects (spaces, schedules, classes) with cloudpickle, so loading a file from a
stranger can run their code. Ours keeps SB3's zip layout (``data`` + one ``.pth`` per module) but ``data`` is
plain JSON: spaces are rebuilt with Minari's JSON space serialisation, classes by name from allow-lists,
schedules from their parameters, and tensors are read with ``torch.load(weights_only=True)``. Writes are
atomic: a temporary file in the same folder, fsynced, then renamed over the target.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
import warnings
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import stable_baselines3
import torch as th
from minari.serialization import deserialize_space, serialize_space
from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule

from sb3_adr.policies import ACTIVATIONS, ADRPolicy

if TYPE_CHECKING:
    from sb3_adr.adr import ADR

MODEL_FORMAT = "sb3-adr-model/1"
DENSITY_FORMAT = "sb3-adr-density/1"
OPTIMIZERS = {"Adam": th.optim.Adam, "AdamW": th.optim.AdamW, "SGD": th.optim.SGD, "RMSprop": th.optim.RMSprop}
MODULES = ("policy", "policy.optimizer", "expert_density", "suboptimal_density")
REQUIRED_MODULES = ("policy", "policy.optimizer")  # the estimators are saved once trained
GENERATOR_MEMBER = "generator.pth"  # the model's RNG state, so a loaded model continues exactly
WEIGHTS_MEMBER = "density_weights.pth"  # W for all of D: one importance-sampled draw, kept so learning continues on it
HYPERPARAMETERS = (
    "dataset",
    "demonstrations",
    "n_demos",
    "batch_size",
    "objective",
    "density_estimator",
    "density_steps",
    "density_learning_rate",
    "density_batch_size",
    "density_kwargs",
    "ade_weight",
    "ade_update",
    "n_importance_samples",
    "normalize_observations",
    "density_from",
    "weight_temperature",
    "max_weight",
    "policy_data",
    "density_log_interval",
    "density_precision",
    "download",
    "tensorboard_log",
    "verbose",
    "seed",
)
STATE = ("num_timesteps", "_n_updates", "density_trained")


class ModelFileError(ValueError):
    """A file that is not a (complete) ADR model or density file."""


def atomic_write(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write ``path`` through a temporary sibling file renamed into place: never a half-written target."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as file:
            write(file)  # some writers (SB3's savers) close the file themselves
        with open(tmp_name, "rb") as file:
            os.fsync(file.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_name)
        raise


def _zip_path(path: str | Path) -> Path:
    path = Path(path)
    return path if path.suffix else path.with_suffix(".zip")


def _tensor_bytes(obj: Any) -> bytes:
    buffer = io.BytesIO()
    th.save(obj, buffer)
    return buffer.getvalue()


# ---------------------------------------------------------------- encoding
def encode_schedule(value: Any) -> float | dict[str, Any]:
    """A float, or SB3's Linear/Constant schedule as plain data; other callables are stored as their value."""
    if isinstance(value, FloatSchedule):
        value = value.value_schedule
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, LinearSchedule):
        return {"type": "LinearSchedule", "start": value.start, "end": value.end, "end_fraction": value.end_fraction}
    if isinstance(value, ConstantSchedule):
        return {"type": "ConstantSchedule", "value": value.val}
    final = float(value(0.0))
    warnings.warn(
        f"learning_rate {value!r} is a custom callable, which cannot be saved without pickle: saved as the constant "
        f"{final} (its value at the end of training). Use a float or stable_baselines3.common.utils.LinearSchedule."
    )
    return final


def decode_schedule(value: float | dict[str, Any]) -> Any:
    if isinstance(value, (int, float)):
        return float(value)
    if value.get("type") == "LinearSchedule":
        return LinearSchedule(value["start"], value["end"], value["end_fraction"])
    if value.get("type") == "ConstantSchedule":
        return ConstantSchedule(value["value"])
    raise ModelFileError(f"Unknown learning-rate schedule {value!r} in the model file.")


def encode_policy_kwargs(policy_kwargs: dict[str, Any]) -> dict[str, Any]:
    encoded = dict(policy_kwargs)
    activation = encoded.get("activation_fn")
    if isinstance(activation, type):
        names = [name for name, cls in ACTIVATIONS.items() if cls is activation]
        if not names:
            raise ValueError(f"activation_fn={activation} cannot be saved: use one of {sorted(ACTIVATIONS)}.")
        encoded["activation_fn"] = names[0]
    optimizer = encoded.get("optimizer_class")
    if isinstance(optimizer, type):
        names = [name for name, cls in OPTIMIZERS.items() if cls is optimizer]
        if not names:
            raise ValueError(f"optimizer_class={optimizer} cannot be saved: use one of {sorted(OPTIMIZERS)}.")
        encoded["optimizer_class"] = names[0]
    json.dumps(encoded)  # anything else must already be plain data
    return encoded


def decode_policy_kwargs(encoded: dict[str, Any]) -> dict[str, Any]:
    decoded = dict(encoded)
    if "activation_fn" in decoded:
        name = decoded["activation_fn"]
        if name not in ACTIVATIONS:
            raise ModelFileError(f"Unknown activation_fn {name!r} in the model file.")
        decoded["activation_fn"] = ACTIVATIONS[name]
    if "optimizer_class" in decoded:
        name = decoded["optimizer_class"]
        if name not in OPTIMIZERS:
            raise ModelFileError(f"Unknown optimizer_class {name!r} in the model file.")
        decoded["optimizer_class"] = OPTIMIZERS[name]
    return decoded


# -------------------------------------------------------------------- model
def model_data(model: ADR) -> dict[str, Any]:
    """Everything but the tensors, as plain JSON data."""
    if model.policy_class is not ADRPolicy:
        raise ValueError(f"Only ADRPolicy can be saved without pickle, got {model.policy_class}.")
    return {
        "format": MODEL_FORMAT,
        "hyperparameters": {name: getattr(model, name) for name in HYPERPARAMETERS},
        "learning_rate": encode_schedule(model.learning_rate),
        "policy_kwargs": encode_policy_kwargs(model.policy_kwargs),
        "state": {name: getattr(model, name) for name in STATE},
        "spaces": {
            "observation_space": serialize_space(model.observation_space, to_string=False),
            "action_space": serialize_space(model.action_space, to_string=False),
            "dataset_observation_space": serialize_space(model.dataset_observation_space, to_string=False),
        },
        "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": th.__version__},
    }


def save_model(model: ADR, path: str | Path) -> None:
    """Write the model zip atomically."""
    path = _zip_path(path)
    data = json.dumps(model_data(model), indent=2)
    modules = _modules(model)
    members = {f"{name}.pth": _tensor_bytes(modules[name].state_dict()) for name in model._get_torch_save_params()[0]}
    members[GENERATOR_MEMBER] = _tensor_bytes(model._generator.get_state())
    if model.density_weights is not None:
        members[WEIGHTS_MEMBER] = _tensor_bytes(model.density_weights.cpu())

    def write(file: IO[bytes]) -> None:
        with zipfile.ZipFile(file, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("data", data)
            for name, content in members.items():
                archive.writestr(name, content)
            archive.writestr("_stable_baselines3_version", stable_baselines3.__version__)

    atomic_write(path, write)


def _modules(model: ADR) -> dict[str, Any]:
    return {
        "policy": model.policy,
        "policy.optimizer": model.policy.optimizer,
        "expert_density": model.expert_density,
        "suboptimal_density": model.suboptimal_density,
    }


def _open_archive(path: str | Path | IO[bytes]) -> zipfile.ZipFile:
    source = path if hasattr(path, "read") else _zip_path(path)
    if not hasattr(source, "read") and not Path(source).exists():
        raise FileNotFoundError(f"No model file at {source}.")
    try:
        return zipfile.ZipFile(source)
    except (zipfile.BadZipFile, EOFError, OSError) as error:
        raise ModelFileError(f"{source} is not an ADR model file: not a complete zip archive ({error}).") from error


def read_data(archive: zipfile.ZipFile, name: str) -> dict[str, Any]:
    try:
        data = json.loads(archive.read("data").decode("utf-8"))
    except KeyError as error:
        raise ModelFileError(f"{name} is not an ADR model file: it has no 'data' entry.") from error
    except (zipfile.BadZipFile, UnicodeDecodeError, json.JSONDecodeError, EOFError, OSError) as error:
        raise ModelFileError(f"{name} is not an ADR model file: unreadable 'data' ({error}).") from error
    if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ModelFileError(
            f"{name} is not an ADR model file saved by sb3-adr (format {found!r}, expected {MODEL_FORMAT!r}). "
            "SB3 models of other algorithms load with their own class."
        )
    return data


def read_parameters(path: str | Path | IO[bytes], device: th.device | str = "cpu") -> dict[str, Any]:
    """State dicts of every module in a model file, read with ``weights_only=True``."""
    from stable_baselines3.common.utils import get_device

    device = get_device(device)
    archive = _open_archive(path)
    with archive:
        name = str(path)
        read_data(archive, name)
        members = set(archive.namelist())
        missing = [module for module in REQUIRED_MODULES if f"{module}.pth" not in members]
        if missing:
            raise ModelFileError(f"{name} is not a complete ADR model file: {missing[0]}.pth is missing.")
        return {
            module: _load_member(archive, f"{module}.pth", name, device)
            for module in MODULES
            if f"{module}.pth" in members
        }


def _load_member(archive: zipfile.ZipFile, member: str, name: str, device: Any) -> Any:
    """One tensor member, read with ``weights_only=True`` (no code from the file can run)."""
    try:
        return th.load(io.BytesIO(archive.read(member)), map_location=device, weights_only=True)
    except Exception as error:  # truncated member, or a pickle that weights_only refuses
        raise ModelFileError(
            f"{name}: cannot read {member} safely ({type(error).__name__}: {str(error)[:300]})."
        ) from error


def load_model(
    cls: type[ADR], path: str | Path | IO[bytes], env: Any, device: th.device | str, overrides: dict[str, Any]
) -> ADR:
    """Rebuild a model from plain data and tensors (see module docstring)."""
    from stable_baselines3.common.utils import get_device

    archive = _open_archive(path)
    with archive:
        data = read_data(archive, str(path))
        names = archive.namelist()
        generator_state = (
            _load_member(archive, GENERATOR_MEMBER, str(path), "cpu") if GENERATOR_MEMBER in names else None
        )
        weights = _load_member(archive, WEIGHTS_MEMBER, str(path), "cpu") if WEIGHTS_MEMBER in names else None
    params = read_parameters(path, device=get_device(device))
    try:
        spaces = {key: deserialize_space(value) for key, value in data["spaces"].items()}
        hyperparameters = dict(data["hyperparameters"])
        learning_rate = decode_schedule(data["learning_rate"])
        policy_kwargs = decode_policy_kwargs(data["policy_kwargs"])
    except (KeyError, TypeError, NotImplementedError, ValueError) as error:
        raise ModelFileError(f"{path} has a malformed 'data' entry ({error}).") from error
    model = cls(
        policy="MlpPolicy",
        env=env,
        device=device,
        learning_rate=learning_rate,
        policy_kwargs=policy_kwargs,
        _init_setup_model=False,
        **hyperparameters,
    )
    if env is not None and model.observation_space != spaces["observation_space"]:
        raise ValueError(
            f"The env's observation space {model.observation_space} differs from the model's "
            f"{spaces['observation_space']}: pass the env the model was trained for."
        )
    if env is not None and model.action_space != spaces["action_space"]:
        raise ValueError(
            f"The env's action space {model.action_space} differs from the model's {spaces['action_space']}."
        )
    model.observation_space = spaces["observation_space"]
    model.action_space = spaces["action_space"]
    model.dataset_observation_space = spaces["dataset_observation_space"]
    for name, value in data["state"].items():
        setattr(model, name, value)
    for name, value in overrides.items():
        setattr(model, name, value)
    model._setup_model()
    model.set_parameters(params, exact_match=True, device=device)
    if isinstance(weights, th.Tensor):
        model.density_weights = weights.to(model.device)
    if generator_state is not None:
        try:
            model._generator.set_state(generator_state)
        except (RuntimeError, TypeError):  # saved on another device type: keep the freshly seeded generator
            warnings.warn("The saved random-generator state is for another device; training continues reseeded.")
    return model


# ------------------------------------------------------------------ density
def save_density(model: ADR, path: str | Path) -> None:
    """Both estimators with their configuration, as one ``torch.save`` of plain data and tensors."""
    payload = {
        "format": DENSITY_FORMAT,
        "density_estimator": model.density_estimator,
        "expert_config": model.expert_density.config(),
        "suboptimal_config": model.suboptimal_density.config(),
        "expert_density": model.expert_density.state_dict(),
        "suboptimal_density": model.suboptimal_density.state_dict(),
        "dataset": str(model.dataset),
        "demonstrations": str(model.demonstrations),
        "n_demos": model.n_demos,
        "ade_weight": model.ade_weight,
        "density_steps": model.density_steps,
    }
    atomic_write(Path(path), lambda file: th.save(payload, file))


def load_density(model: ADR, path: str | Path) -> None:
    """Load estimators saved by ``save_density`` into ``model``; their configuration must match."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"density_from={str(path)!r}: no such file. Save one with model.save_density(path).")
    try:
        payload = th.load(path, map_location=model.device, weights_only=True)
    except Exception as error:
        raise ModelFileError(f"density_from={str(path)!r} is not a readable density file ({error}).") from error
    if not isinstance(payload, dict) or payload.get("format") != DENSITY_FORMAT:
        raise ModelFileError(f"density_from={str(path)!r} was not written by ADR.save_density.")
    for role in ("expert", "suboptimal"):
        module = getattr(model, f"{role}_density")
        saved = payload[f"{role}_config"]
        if saved != module.config():
            raise ValueError(
                f"density_from={str(path)!r}: its {role} estimator {saved} does not match this model's "
                f"{module.config()} (density_estimator, density_kwargs and the data's dimensions must agree)."
            )
        module.load_state_dict(payload[f"{role}_density"])
        module.eval()
