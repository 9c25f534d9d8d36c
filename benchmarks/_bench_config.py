"""Benchmark configuration: task lists, profiles and algorithms read from ``benchmarks/configs/*.yaml``
(``_bench_plan.py`` turns a selection of them into runs).

The YAML files are the single place where tasks, budgets and algorithms are defined, so that changing what runs
never needs a code change. Everything here is plain data (frozen dataclasses): jobs are pickled to process-pool
and Ray workers, and a run's settings are hashed so that a rerun can tell a finished run from a different one.
"""

from __future__ import annotations

import fnmatch
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import yaml

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
# Files of the config folder that are not task lists.
NON_SUITE_FILES = {"profiles.yaml", "algorithms.yaml", "published.yaml"}
# What trains an algorithm: sb3_adr's ADR, or d3rlpy in its own virtual environment (_bench_oracle.py).
ENGINES = ("sb3_adr", "d3rlpy")
# The task domains the d3rlpy engine can run. Its environment (gymnasium 1.0, no gymnasium-robotics) makes the
# Gym-MuJoCo envs and evaluates there; on Adroit it exports its policy at every evaluation and the project's
# process evaluates it (_bench_oracle.py). Kitchen's Dict observations are not exported.
ORACLE_DOMAINS = ("gym_mujoco", "adroit")
ORACLE_ENV_DOMAINS = ("gym_mujoco",)  # the domains whose envs the oracle environment itself can make


class ConfigError(ValueError):
    """A malformed or inconsistent benchmark configuration, or a selection that matches nothing."""


@dataclass(frozen=True)
class Task:
    """One task of one source: the data (D^ and the dataset D* comes from) and how it is scored.

    :param name: task name, e.g. ``"hopper-medium"``
    :param suite: the task list it comes from (the YAML file's ``suite``)
    :param source: which ids these are (``local``, ``minari``, ``embedded``, ``synthetic``, ...)
    :param env_id: Gymnasium env id (fallback when the dataset records no env)
    :param dataset: D^, a Minari id (``None`` when unavailable)
    :param demonstrations: the dataset whose top ``n_demos`` episodes are D*
    :param n_demos: number of demonstration episodes
    :param domain: ``gym_mujoco``, ``adroit`` or ``kitchen``
    :param paper_objective: the objective behind the paper's published ADR number
    :param success_rate: also record the success rate (Adroit)
    :param reference: (random, expert) returns for the normalised score; ``None``: from the dataset
    :param unavailable: why the task cannot run with this source (``None`` when it can)
    :param maker: ``"embedded"`` / ``"synthetic"``: the sb3_adr.datasets maker that creates missing datasets
    :param hint: how to get a missing dataset (``{env_id}`` and ``{dataset_id}`` filled in): the suite's
        ``hints`` for the source, or the source block's own ``hint`` where its datasets need another recipe
    """

    name: str
    suite: str
    source: str
    env_id: str
    dataset: str | None
    demonstrations: str | None
    n_demos: int
    domain: str
    paper_objective: str = "upper_bound"
    success_rate: bool = False
    reference: tuple[float, float] | None = None
    unavailable: str | None = None
    maker: str | None = None
    hint: str | None = None
    demonstrations_action_noise: float = 0.0  # a profile's noise grid sets it per run (the robustness study)

    @property
    def dataset_ids(self) -> tuple[str, ...]:
        """The distinct dataset ids this task reads."""
        ids = [self.dataset, self.demonstrations]
        return tuple(dict.fromkeys(i for i in ids if i is not None))


@dataclass(frozen=True)
class Algorithm:
    """An algorithm of the benchmark: an ADR configuration (objective, lambda, which data trains the policy).

    :param name: the name written to runs.jsonl
    :param label: readable name for the report
    :param role: ``adr``, ``baseline``, ``ablation`` or ``oracle`` (uses the true rewards, which ADR does not)
    :param objective: ADR ``objective``
    :param ade_weight: ADR ``ade_weight`` (lambda)
    :param policy_data: ADR ``policy_data``
    :param same_as: another algorithm that computes exactly this one (run once, under that name)
    :param engine: ``sb3_adr`` (ADR with the settings above) or ``d3rlpy`` (an oracle offline-RL baseline)
    :param engine_kwargs: the d3rlpy algorithm (``algorithm: iql``) and its hyper-parameters
    :param domains: the task domains it runs on (empty: all); the plan leaves out the other tasks
    :param model_kwargs: more keyword arguments of the ``ADR`` constructor (hashed into the settings only when set)
    """

    name: str
    label: str
    role: str
    objective: str = "upper_bound"
    ade_weight: float = 1.0
    policy_data: str = "all"
    same_as: str | None = None
    engine: str = "sb3_adr"
    engine_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)
    domains: tuple[str, ...] = ()
    model_kwargs: dict[str, Any] = field(default_factory=dict, hash=False)

    @property
    def needs_density(self) -> bool:
        """Trains the density estimators (``sb3_adr.objectives``' record of the objective says so)."""
        from sb3_adr.objectives import get_objective

        return self.engine == "sb3_adr" and get_objective(self.objective).needs_density

    @property
    def stacks(self) -> bool:
        """Seeds of it can train as one batched model (``sb3_adr.learn_stacked``); an oracle's cannot."""
        from sb3_adr.objectives import get_objective

        return self.engine == "sb3_adr" and get_objective(self.objective).stacks

    def runs_on(self, task: Task) -> bool:
        return not self.domains or task.domain in self.domains


@dataclass(frozen=True)
class Profile:
    """A budget (the protocol of docs/index.md, Honesty notes, with these numbers) and the selection it runs."""

    name: str
    description: str
    source: str
    tasks: tuple[str, ...]
    algorithms: tuple[str, ...]
    seeds: tuple[int, ...]
    density_steps: int
    updates: int
    eval_every: int
    eval_episodes: int
    final_window: int
    batch_size: int
    learning_rate: float
    density_estimator: str
    density_learning_rate: float
    density_batch_size: int
    n_importance_samples: int
    log_interval: int
    density_kwargs: dict[str, Any] = field(default_factory=dict)
    n_demos: tuple[int, ...] | None = None  # None: each task list's own; the run's n_demos is in its task
    # the robustness study's w of a + w N(0, 1) on D*'s actions, one run per value (the run's is in its task)
    demonstrations_action_noise: tuple[float, ...] = (0.0,)
    # Checkpoint selection by the reward-free criterion: at every evaluation of an imitation run (the oracles have
    # none) this many more episodes, on reset seeds of their own, whose state distance to D* alone is kept; the
    # policy nearest D* is scored once more at the end (the record's `checkpoint_selection`). It changes nothing
    # trained nor the final score, so it is not in the budget: runs with and without it share their settings hash.
    selection_episodes: int = 0

    def budget(self) -> dict[str, Any]:
        """The numbers that define a run's training and evaluation (hashed into the run's settings)."""
        data = asdict(self)
        grids = ("n_demos", "demonstrations_action_noise")  # per-task data, not budget: in the task's hash
        extras = ("selection_episodes",)  # measured beside the protocol, never changing it
        for key in ("name", "description", "source", "tasks", "algorithms", "seeds", "log_interval", *grids, *extras):
            data.pop(key)
        return data


@dataclass
class Config:
    """Everything read from the config folder."""

    tasks: dict[tuple[str, str], Task]
    suites: dict[str, list[str]]
    profiles: dict[str, Profile]
    algorithms: dict[str, Algorithm]
    published: dict[str, Any]

    @property
    def sources(self) -> list[str]:
        return sorted({source for _, source in self.tasks})

    @property
    def adr_algorithms(self) -> tuple[str, ...]:
        """The algorithms of role ``adr``, in the order of algorithms.yaml: the report compares each with every
        other algorithm (findings, probabilities of improvement) and draws the t-SNE from the first."""
        return tuple(name for name, algorithm in self.algorithms.items() if algorithm.role == "adr")


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML ({error}).") from error
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level.")
    return data


def _parse_task(name: str, raw: dict[str, Any], suite: dict[str, Any], path: Path) -> list[Task]:
    """Tasks of one YAML entry, one per source listed in it."""
    merged = {**suite.get("defaults", {}), **raw}
    common = {key: merged[key] for key in ("n_demos", "domain", "env_id") if key in merged}
    missing = {"n_demos", "domain", "env_id"} - set(common)
    if missing:
        raise ConfigError(f"{path}: task {name!r} lacks {sorted(missing)} (set them on the task or in defaults).")
    sources = [key for key, value in raw.items() if isinstance(value, dict)]
    if not sources:
        raise ConfigError(f"{path}: task {name!r} has no source (e.g. `local: {{dataset: ..., demonstrations: ...}}`).")
    reference = merged.get("reference")
    tasks = []
    for source in sources:
        ids = raw[source]
        unavailable = ids.get("unavailable")
        if unavailable is None and not {"dataset", "demonstrations"} <= set(ids):
            raise ConfigError(f"{path}: task {name!r}, source {source!r} needs `dataset` and `demonstrations`.")
        tasks.append(
            Task(
                name=name,
                suite=suite["suite"],
                source=source,
                env_id=str(common["env_id"]),
                dataset=ids.get("dataset"),
                demonstrations=ids.get("demonstrations"),
                n_demos=int(common["n_demos"]),
                domain=str(common["domain"]),
                paper_objective=str(merged.get("paper_objective", "upper_bound")),
                success_rate=bool(merged.get("success_rate", False)),
                reference=None if reference is None else (float(reference[0]), float(reference[1])),
                unavailable=unavailable,
                maker=suite.get("maker"),
                hint=ids.get("hint", suite.get("hints", {}).get(source)),  # a task's own recipe wins
            )
        )
    return tasks


def _read_suites(paths: list[Path]) -> tuple[dict[tuple[str, str], Task], dict[str, list[str]]]:
    tasks: dict[tuple[str, str], Task] = {}
    suites: dict[str, list[str]] = {}
    for path in paths:
        suite = _read_yaml(path)
        if "suite" not in suite or not isinstance(suite.get("tasks"), dict):
            raise ConfigError(f"{path}: a task list needs `suite: NAME` and a `tasks:` mapping.")
        names = suites.setdefault(str(suite["suite"]), [])
        for name, raw in suite["tasks"].items():
            for task in _parse_task(str(name), raw, suite, path):
                key = (task.name, task.source)
                if key in tasks:
                    raise ConfigError(f"{path}: task {task.name!r} is defined twice for source {task.source!r}.")
                tasks[key] = task
            if name not in names:
                names.append(str(name))
    return tasks, suites


def _read_profiles(path: Path) -> dict[str, Profile]:
    data = _read_yaml(path)
    defaults = data.get("defaults", {})
    profiles = {}
    for name, raw in data.get("profiles", {}).items():
        merged = {**defaults, **raw}
        try:
            profiles[name] = Profile(
                name=name,
                description=" ".join(str(merged.get("description", "")).split()),
                source=str(merged["source"]),
                tasks=tuple(merged["tasks"]),
                algorithms=tuple(merged["algorithms"]),
                seeds=tuple(int(seed) for seed in merged["seeds"]),
                density_steps=int(merged["density_steps"]),
                updates=int(merged["updates"]),
                eval_every=int(merged["eval_every"]),
                eval_episodes=int(merged["eval_episodes"]),
                final_window=int(merged["final_window"]),
                batch_size=int(merged["batch_size"]),
                learning_rate=float(merged["learning_rate"]),
                density_estimator=str(merged["density_estimator"]),
                density_learning_rate=float(merged["density_learning_rate"]),
                density_batch_size=int(merged["density_batch_size"]),
                n_importance_samples=int(merged["n_importance_samples"]),
                log_interval=int(merged["log_interval"]),
                density_kwargs=dict(merged.get("density_kwargs") or {}),
                n_demos=_n_demos(merged.get("n_demos")),
                demonstrations_action_noise=_noise_grid(merged.get("demonstrations_action_noise", 0.0)),
                selection_episodes=int(merged.get("selection_episodes", 0)),
            )
        except KeyError as error:
            raise ConfigError(f"{path}: profile {name!r} lacks {error.args[0]!r}.") from error
        if profiles[name].updates % profiles[name].eval_every:
            raise ConfigError(f"{path}: profile {name!r}: updates must be a multiple of eval_every.")
        if profiles[name].selection_episodes < 0:
            raise ConfigError(f"{path}: profile {name!r}: selection_episodes must be 0 (none) or more.")
    return profiles


def _n_demos(value: Any) -> tuple[int, ...] | None:
    """A profile's ``n_demos``: absent (each task list's own), one number, or a list of them."""
    if value is None:
        return None
    values = value if isinstance(value, (list, tuple)) else [value]
    return tuple(dict.fromkeys(int(n) for n in values))


def _noise_grid(value: Any) -> tuple[float, ...]:
    """A profile's ``demonstrations_action_noise``: one value or a list of them, each >= 0."""
    try:
        values = tuple(dict.fromkeys(float(w) for w in (value if isinstance(value, (list, tuple)) else [value])))
    except (TypeError, ValueError) as error:
        raise ConfigError(f"demonstrations_action_noise {value!r}: give numbers ({error}).") from error
    if not all(0 <= w < float("inf") for w in values) or len({f"{w:g}" for w in values}) < len(values):
        raise ConfigError(
            f"demonstrations_action_noise {list(values)}: every value is a standard deviation (finite, >= 0), and "
            "they must differ in their key suffix (__w<w>, 6 significant digits)."
        )
    return values


def _read_algorithms(path: Path) -> dict[str, Algorithm]:
    algorithms = {}
    for name, raw in _read_yaml(path).items():
        if "demonstrations_action_noise" in (raw.get("model_kwargs") or {}):
            raise ConfigError(
                f"{path}: {name}: demonstrations_action_noise is a profile's grid (profiles.yaml), not model_kwargs: "
                "there it gets its own keys, estimators and report rows."
            )
        algorithms[name] = Algorithm(
            name=name,
            label=str(raw.get("label", name)),
            role=str(raw.get("role", "baseline")),
            objective=str(raw.get("objective", "upper_bound")),
            ade_weight=float(raw.get("ade_weight", 1.0)),
            policy_data=str(raw.get("policy_data", "all")),
            same_as=raw.get("same_as"),
            engine=str(raw.get("engine", "sb3_adr")),
            engine_kwargs=dict(raw.get("engine_kwargs") or {}),
            domains=tuple(raw.get("domains") or ()),
            model_kwargs=dict(raw.get("model_kwargs") or {}),
        )
    for algorithm in algorithms.values():
        if algorithm.same_as is not None and algorithm.same_as not in algorithms:
            raise ConfigError(f"{path}: {algorithm.name}.same_as names an unknown algorithm {algorithm.same_as!r}.")
        if algorithm.engine not in ENGINES:
            raise ConfigError(f"{path}: {algorithm.name}.engine is {algorithm.engine!r}; choose from {ENGINES}.")
        if algorithm.engine == "d3rlpy" and "algorithm" not in algorithm.engine_kwargs:
            raise ConfigError(f"{path}: {algorithm.name} (engine d3rlpy) needs engine_kwargs.algorithm (iql or cql).")
        oracle_domains_ok = bool(algorithm.domains) and set(algorithm.domains) <= set(ORACLE_DOMAINS)
        if algorithm.engine == "d3rlpy" and not oracle_domains_ok:
            raise ConfigError(
                f"{path}: {algorithm.name} (engine d3rlpy) needs `domains` within {list(ORACLE_DOMAINS)}: its "
                "data export takes Box observations only (Kitchen's are dicts)."
            )
    return algorithms


def _read_published(path: Path) -> dict[str, Any]:
    """published.yaml, with its ``other_methods`` tables checked: a row must have one number (or null) per column,
    or the report would put a number under another method's name."""
    published = _read_yaml(path)
    for name, table in (published.get("other_methods") or {}).items():
        if (
            not isinstance(table, dict)
            or not {"caption", "columns", "rows"} <= set(table)
            or not isinstance(table["rows"], dict)
        ):
            raise ConfigError(f"{path}: other_methods.{name} needs `caption`, `columns` and `rows` (task: values).")
        for task, values in table["rows"].items():
            if not isinstance(values, list) or len(values) != len(table["columns"]):
                raise ConfigError(
                    f"{path}: other_methods.{name}.rows.{task} needs one value per column "
                    f"({len(table['columns'])}: {table['columns']}; null where the paper prints none)."
                )
            if not all(value is None or isinstance(value, (int, float)) for value in values):
                raise ConfigError(f"{path}: other_methods.{name}.rows.{task}: numbers or null only, got {values}.")
    return published


def load_config(config_dir: str | Path = CONFIG_DIR, extra_suites: list[str | Path] | tuple = ()) -> Config:
    """Read every task list, the profiles, the algorithms and the published numbers.

    :param config_dir: folder with ``profiles.yaml``, ``algorithms.yaml``, ``published.yaml`` and task lists
    :param extra_suites: more task-list files (e.g. a user's own datasets)
    """
    config_dir = Path(config_dir)
    suite_paths = sorted(p for p in config_dir.glob("*.yaml") if p.name not in NON_SUITE_FILES)
    suite_paths += [Path(p) for p in extra_suites]
    tasks, suites = _read_suites(suite_paths)
    published_path = config_dir / "published.yaml"
    config = Config(
        tasks=tasks,
        suites=suites,
        profiles=_read_profiles(config_dir / "profiles.yaml"),
        algorithms=_read_algorithms(config_dir / "algorithms.yaml"),
        published=_read_published(published_path) if published_path.exists() else {},
    )
    for profile in config.profiles.values():
        unknown = sorted(set(profile.algorithms) - set(config.algorithms))
        if unknown:
            raise ConfigError(f"profile {profile.name!r} names unknown algorithms {unknown}.")
    return config


# ------------------------------------------------------------------------------------------------ selection
def select_tasks(config: Config, source: str, patterns: list[str] | tuple[str, ...]) -> list[Task]:
    """Tasks of ``source`` whose name, or whose suite's name, matches one of the glob patterns (config order)."""
    if source not in config.sources:
        raise ConfigError(f"Unknown --source {source!r}: the task lists define {config.sources}.")
    selected: list[Task] = []
    for pattern in patterns:
        matched = [
            task
            for (name, task_source), task in config.tasks.items()
            if task_source == source and any(fnmatch.fnmatchcase(value, pattern) for value in (name, task.suite))
        ]
        if not matched:
            names = sorted({name for name, task_source in config.tasks if task_source == source})
            raise ConfigError(f"--tasks {pattern!r} matches no task of source {source!r}; its tasks are {names}.")
        selected += [task for task in matched if task not in selected]
    return selected


def resolve_algorithms(config: Config, names: list[str] | tuple[str, ...]) -> list[Algorithm]:
    """The algorithms to run: aliases (``same_as``) are replaced by what computes them, duplicates dropped."""
    resolved: list[Algorithm] = []
    for name in names:
        if name not in config.algorithms:
            raise ConfigError(f"Unknown algorithm {name!r}; choose from {sorted(config.algorithms)}.")
        algorithm = config.algorithms[name]
        if algorithm.same_as is not None:
            algorithm = config.algorithms[algorithm.same_as]
        if algorithm not in resolved:
            resolved.append(algorithm)
    return resolved
