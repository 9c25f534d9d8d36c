"""Saving and loading ADR models without pickle.

SB3's zip format stores some objects (spaces, schedules, classes) with cloudpickle, so loading a file from a
stranger can run their code. Ours keeps SB3's zip layout (``data`` + one ``.pth`` per module) but ``data`` is
plain JSON: spaces are rebuilt with Minari's JSON space serialisation, classes by name from allow-lists,
schedules from their parameters, and tensors are read with ``torch.load(weights_only=True)``. Writes to a path
are atomic: a temporary file in the same folder, fsynced, then renamed over the target (a file object is written
directly). A policy saved alone (``ADRPolicy.save``) is one ``torch.save`` of its state dict and its constructor
arguments as a JSON string.
"""

from __future__ import annotations

import io
import json
import warnings
import zipfile
from operator import attrgetter
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import stable_baselines3
import torch as th
from minari.serialization import deserialize_space, serialize_space
from stable_baselines3.common.utils import ConstantSchedule, FloatSchedule, LinearSchedule, get_device, get_system_info

from sb3_adr.data import dataset_name
from sb3_adr.policies import ADRPolicy
from sb3_adr.policy_file import (
    ModelFileError,
    decode_policy_kwargs,
    encode_policy_kwargs,
    printable,
    torch_error,
    write_to,
    zip_path,
)

if TYPE_CHECKING:
    from sb3_adr.adr import ADR

MODEL_FORMAT = "sb3-adr-model/1"
# fmt: off
# the discriminator of "iswbc" / "dwbc" (and its optimizer), saved for those objectives only
MODULES = (
    "policy", "policy.optimizer", "expert_density", "suboptimal_density", "discriminator", "discriminator_optimizer",
)
REQUIRED_MODULES = ("policy", "policy.optimizer")  # the estimators are saved once trained
GENERATOR_MEMBER = "generator.pth"  # the model's RNG state, so a loaded model continues exactly
WEIGHTS_MEMBER = "density_weights.pth"  # W for all of D: one importance-sampled draw, kept so learning continues on it
SYSTEM_INFO_MEMBER = "system_info.txt"  # SB3's: plain text, for ADR.load(print_system_info=True)
SPACES = ("observation_space", "action_space", "dataset_observation_space")
HYPERPARAMETERS = (
    "dataset", "demonstrations", "n_demos", "batch_size", "objective", "density_estimator", "density_steps",
    "density_learning_rate", "density_batch_size", "density_kwargs", "ade_weight", "ade_update",
    "n_importance_samples", "normalize_observations", "density_from", "weight_temperature", "max_weight",
    "auxiliary_weight", "policy_data", "observation_statistics", "demonstrations_action_noise",
    "density_log_interval", "density_precision", "download", "tensorboard_log", "verbose", "seed",
)
# fmt: on
STATE = (
    "num_timesteps",
    "_n_updates",
    "density_trained",
    "discriminator_trained",
    "density_weights_data_hash",
    "dataset_episodes",  # the episodes of a filtered dataset (None: all); reset when the dataset is replaced
    "demonstrations_episodes",
    "demonstrations_noise_seed",  # what D*'s action noise was drawn from: a new seed on load keeps the same D*
    "_weight_statistics",  # how the last learn weighed the data: weight_statistics() after load (absent: {})
)
# Every attribute the model file holds: ADR.save refuses to exclude these (and there is nothing else to include).
SAVED_NAMES = (*MODULES, *HYPERPARAMETERS, *STATE, *SPACES, "learning_rate", "policy_kwargs", "density_weights")
# Stored names that ADR.load cannot take from custom_objects or keyword arguments: the file's tensors decide
# them after those are applied. Each maps to why, and what to call after loading instead.
NOT_REPLACEABLE = {
    "density_trained": (
        "it follows the file, which holds the estimators once trained (they are then loaded). To train them "
        "further, call model.pretrain_density() after loading (learn then recomputes W); to use estimators saved "
        "by save_density, model.load_density(path); for new ones, build a new ADR"
    ),
    "density_from": (
        "the estimators come from the file (density_from is read only when an ADR is built). To use estimators "
        "saved by save_density, call model.load_density(path) after loading"
    ),
    "density_weights": (
        "W is read from the file, or recomputed by learn. To use other weights, call model.set_density_weights(W) "
        "after loading"
    ),
    "density_weights_data_hash": (
        "it records which data the saved W was computed on, and learn compares it with the data it reads (W is "
        "recomputed for other data). To use other weights, call model.set_density_weights(W) after loading"
    ),
}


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


# -------------------------------------------------------------------- model
def model_data(model: ADR) -> dict[str, Any]:
    """Everything but the tensors, as plain JSON data."""
    if model.policy_class is not ADRPolicy:
        raise ValueError(f"Only ADRPolicy can be saved without pickle, got {model.policy_class}.")
    return {
        "format": MODEL_FORMAT,
        "hyperparameters": {name: _saved_hyperparameter(model, name) for name in HYPERPARAMETERS},
        "learning_rate": encode_schedule(model.learning_rate),
        "policy_kwargs": encode_policy_kwargs(model.policy_kwargs),
        "state": {name: getattr(model, name) for name in STATE},
        "spaces": {name: serialize_space(getattr(model, name), to_string=False) for name in SPACES},
        "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": th.__version__},
    }


def _saved_hyperparameter(model: ADR, name: str) -> Any:
    """The JSON value of a hyperparameter: a dataset given as a ``MinariDataset`` is saved as its id (its
    episodes go to ``dataset_episodes``)."""
    value = getattr(model, name)
    if name in ("dataset", "demonstrations") and value is not None:
        return dataset_name(value)
    return value


def save_model(model: ADR, path: str | Path | IO[bytes]) -> None:
    """Write the model zip: atomically to a path (``.zip`` added when missing), or into a writable binary file."""
    data = json.dumps(model_data(model), indent=2)
    members = {
        f"{name}.pth": _tensor_bytes(attrgetter(name)(model).state_dict()) for name in model._get_torch_save_params()[0]
    }
    members[GENERATOR_MEMBER] = _tensor_bytes(model._generator.get_state())
    if model.density_weights is not None:
        members[WEIGHTS_MEMBER] = _tensor_bytes(model.density_weights.cpu())

    def write(file: IO[bytes]) -> None:
        with zipfile.ZipFile(file, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            archive.writestr("data", data)
            for name, content in members.items():
                archive.writestr(name, content)
            archive.writestr("_stable_baselines3_version", stable_baselines3.__version__)
            archive.writestr(SYSTEM_INFO_MEMBER, get_system_info(print_info=False)[1])

    write_to(path if hasattr(path, "write") else zip_path(path), write)


def _open_archive(path: str | Path | IO[bytes]) -> zipfile.ZipFile:
    source = path if hasattr(path, "read") else zip_path(path)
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
        hint = ""
        if any(member.endswith("/data.pkl") for member in archive.namelist()):
            hint = (
                " It is a PyTorch file: a policy saved alone (model.policy.save) loads with "
                "sb3_adr.policies.ADRPolicy.load(path), estimators (save_density) with model.load_density(path)."
            )
        raise ModelFileError(f"{name} is not an ADR model file: it has no 'data' entry.{hint}") from error
    except (zipfile.BadZipFile, UnicodeDecodeError, json.JSONDecodeError, EOFError, OSError) as error:
        raise ModelFileError(f"{name} is not an ADR model file: unreadable 'data' ({error}).") from error
    if not isinstance(data, dict) or data.get("format") != MODEL_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise ModelFileError(
            f"{name} is not an ADR model file saved by sb3-adr (format {found!r}, expected {MODEL_FORMAT!r}). "
            "SB3 models of other algorithms load with their own class."
        )
    return data


def read_saved_state(path: str | Path | IO[bytes]) -> dict[str, Any]:
    """The ``state`` section of a model file (counters, ``density_trained``, ``discriminator_trained``, ...)."""
    with _open_archive(path) as archive:
        state = read_data(archive, str(path)).get("state", {})
    if hasattr(path, "seek"):
        path.seek(0)
    return state


def read_parameters(path: str | Path | IO[bytes], device: th.device | str = "cpu") -> dict[str, Any]:
    """State dicts of every module in a model file, read with ``weights_only=True`` (for ``set_parameters``)."""
    with _open_archive(path) as archive:
        read_data(archive, str(path))
        return _read_parameters(archive, str(path), get_device(device))


def _read_parameters(archive: zipfile.ZipFile, name: str, device: th.device) -> dict[str, Any]:
    members = set(archive.namelist())
    missing = [module for module in REQUIRED_MODULES if f"{module}.pth" not in members]
    if missing:
        raise ModelFileError(f"{name} is not a complete ADR model file: {missing[0]}.pth is missing.")
    return {
        module: _load_member(archive, f"{module}.pth", name, device) for module in MODULES if f"{module}.pth" in members
    }


def _load_member(archive: zipfile.ZipFile, member: str, name: str, device: Any) -> Any:
    """One tensor member, read with ``weights_only=True`` (no code from the file can run)."""
    try:
        return th.load(io.BytesIO(archive.read(member)), map_location=device, weights_only=True)
    except Exception as error:  # truncated member, or a pickle that weights_only refuses
        raise ModelFileError(f"{name}: cannot read {member} safely ({torch_error(error)}).") from error


def load_model(
    cls: type[ADR],
    path: str | Path | IO[bytes],
    env: Any,
    device: th.device | str,
    overrides: dict[str, Any],
    custom_objects: dict[str, Any] | None = None,
    print_system_info: bool = False,
) -> ADR:
    """Rebuild a model from plain data and tensors (see module docstring), reading the archive once.

    As in SB3, ``custom_objects`` replaces saved attributes as they are read (see ``decode_fields``), and
    ``overrides`` (``ADR.load``'s keyword arguments) are set afterwards, so they win over both. Names in
    ``NOT_REPLACEABLE`` are refused in both. A new ``seed`` reseeds the model's generator instead of restoring
    the saved generator state. The system info is printed once the file is known to be an ADR model file.
    """
    if custom_objects is not None and not isinstance(custom_objects, dict):
        raise TypeError(f"custom_objects must be a dict or None, got {type(custom_objects).__name__}.")
    custom_objects = custom_objects or {}
    _refuse_not_replaceable(custom_objects, in_custom_objects=True)
    _refuse_not_replaceable(overrides, in_custom_objects=False)
    name = str(path)
    with _open_archive(path) as archive:
        data = read_data(archive, name)
        if print_system_info:
            _print_system_info(archive, data)
        params = _read_parameters(archive, name, get_device(device))
        members = archive.namelist()
        generator_state = _load_member(archive, GENERATOR_MEMBER, name, "cpu") if GENERATOR_MEMBER in members else None
        weights = _load_member(archive, WEIGHTS_MEMBER, name, "cpu") if WEIGHTS_MEMBER in members else None
    fields = decode_fields(data, name, custom_objects)
    model = cls(
        policy="MlpPolicy",
        env=env,
        device=device,
        learning_rate=_loaded_learning_rate(fields["learning_rate"]),
        policy_kwargs=fields["policy_kwargs"],
        _init_setup_model=False,
        **{key: fields[key] for key in data["hyperparameters"]},
    )
    _check_env_spaces(model, env, fields)
    for name in SPACES:
        setattr(model, name, fields[name])
    for name in data["state"]:
        setattr(model, name, fields[name])
    for name, value in overrides.items():
        setattr(model, name, value)
    for role in ("dataset", "demonstrations"):  # a replaced dataset comes whole, or as the MinariDataset given
        if (role in overrides or role in custom_objects) and f"{role}_episodes" not in {**custom_objects, **overrides}:
            setattr(model, f"{role}_episodes", None)
    model._setup_model()
    model.set_parameters(params, exact_match=True, device=device)
    if isinstance(weights, th.Tensor):
        model.density_weights = weights.to(model.device)
    if generator_state is not None and "seed" not in custom_objects and "seed" not in overrides:
        try:
            model._generator.set_state(generator_state)
        except (RuntimeError, TypeError):  # saved on another device type: keep the freshly seeded generator
            warnings.warn("The saved random-generator state is for another device; training continues reseeded.")
    return model


def _loaded_learning_rate(value: Any) -> Any:
    """A rate of 0 as ``ConstantSchedule(0.0)``: rl-baselines3-zoo's enjoy.py loads every model with
    ``custom_objects={"learning_rate": 0.0}`` (a frozen policy, for prediction), but ADR's constructor refuses a
    0 rate, which is a typo when training. Anything else goes to the constructor's checks unchanged."""
    if isinstance(value, (int, float)) and not isinstance(value, bool) and value == 0:
        return ConstantSchedule(0.0)
    return value


def _refuse_not_replaceable(values: dict[str, Any], in_custom_objects: bool) -> None:
    """Refuse what would be silently undone: the file's tensors are loaded after custom_objects and kwargs."""
    for key in NOT_REPLACEABLE:
        if key in values:
            given = f"custom_objects={{{key!r}: ...}}" if in_custom_objects else f"{key}=..."
            raise ValueError(f"ADR.load(path, {given}) cannot take effect: {NOT_REPLACEABLE[key]}.")


def decode_fields(data: dict[str, Any], name: str, custom_objects: dict[str, Any]) -> dict[str, Any]:
    """Every saved attribute by name (hyperparameters, learning rate, policy kwargs, state, spaces), decoded.

    Those named in ``custom_objects`` are taken from it and never decoded (SB3's semantics, so a file whose entry
    cannot be read still loads). ``lr_schedule`` is dropped silently: ADR derives it from ``learning_rate``, so
    rl-baselines3-zoo's ``{"learning_rate": 0.0, "lr_schedule": ...}`` works, and ``lr_schedule`` alone keeps the
    saved rate. Other names the file does not store are dropped with a warning (SB3 drops them silently).
    """
    try:
        stored = {
            **data["hyperparameters"],
            "learning_rate": data["learning_rate"],
            "policy_kwargs": data["policy_kwargs"],
            **data["state"],
            **{key: data["spaces"][key] for key in SPACES},
        }
    except (KeyError, TypeError) as error:
        raise ModelFileError(f"{name} has a malformed 'data' entry ({error!r}).") from error
    unknown = sorted(set(custom_objects) - set(stored) - {"lr_schedule"})
    if unknown:
        replaceable = sorted(set(stored) - set(NOT_REPLACEABLE))
        warnings.warn(
            f"custom_objects names {unknown}, which {name} does not store, so there is nothing to replace: ignored. "
            f"It can replace: {replaceable}. Set other attributes with keyword arguments instead: "
            "ADR.load(path, attribute=value).",
            stacklevel=4,  # the caller of ADR.load
        )
    try:
        fields = {key: _decode_field(key, value) for key, value in stored.items() if key not in custom_objects}
    except (KeyError, TypeError, NotImplementedError, ValueError) as error:
        raise ModelFileError(f"{name} has a malformed 'data' entry ({error}).") from error
    fields.update({key: value for key, value in custom_objects.items() if key in stored})
    return fields


def _decode_field(key: str, value: Any) -> Any:
    if key == "learning_rate":
        return decode_schedule(value)
    if key == "policy_kwargs":
        return decode_policy_kwargs(value)
    if key in SPACES:
        return deserialize_space(value)
    return value


def _check_env_spaces(model: ADR, env: Any, fields: dict[str, Any]) -> None:
    if env is not None and model.observation_space != fields["observation_space"]:
        raise ValueError(
            f"The env's observation space {model.observation_space} differs from the model's "
            f"{fields['observation_space']}: pass the env the model was trained for."
        )
    if env is not None and model.action_space != fields["action_space"]:
        raise ValueError(
            f"The env's action space {model.action_space} differs from the model's {fields['action_space']}."
        )


def _print_system_info(archive: zipfile.ZipFile, data: dict[str, Any]) -> None:
    """SB3's ``print_system_info``: this machine's system info, then the one saved in the (open) model file.

    A file without ``system_info.txt`` (e.g. rewritten by another tool) has only the versions in ``data``: those are
    printed.
    The saved text is printed without control characters (a file from a stranger cannot drive the terminal).
    """
    print("== CURRENT SYSTEM INFO ==")
    get_system_info(print_info=True)
    print("== SAVED MODEL SYSTEM INFO ==")
    if SYSTEM_INFO_MEMBER in archive.namelist():
        print(printable(archive.read(SYSTEM_INFO_MEMBER).decode("utf-8", errors="replace")))
        return
    versions = data.get("versions", {})
    listed = ", ".join(f"{key} {value}" for key, value in versions.items()) or "none"
    print(printable(f"Not stored in the file; it records only these versions: {listed}\n"))
