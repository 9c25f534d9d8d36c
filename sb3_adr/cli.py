"""The ``sb3-adr`` console script: behaviour policies and local Minari datasets.

Examples::

    sb3-adr behavior train Walker2d-v5 --steps 1000000 --checkpoint-every 20000 --out runs/behavior/Walker2d-v5
    sb3-adr behavior export-actor runs/behavior/Hopper-v5/sac_520000.zip --out hopper_expert_actor.pt
    sb3-adr datasets make Hopper-v5 --from runs/behavior/Hopper-v5 --size 1000000
    sb3-adr datasets embedded
    sb3-adr datasets synthetic AdroitHandDoor-v1
    sb3-adr datasets adroit --from /work/shared/adroit_dapg --tasks door --size 500
    sb3-adr datasets list
    sb3-adr datasets info local/hopper/medium-v0
    sb3-adr weights adr_hopper.zip --out adr_hopper_weights.csv
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from typing import Any


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text}")
    return value


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction strictly between 0 and 1, got {text}")
    return value


def _set_threads(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


def _cmd_behavior_train(args: argparse.Namespace) -> int:
    from sb3_adr.datasets.behavior import train_behavior

    _set_threads(args.threads)
    records = train_behavior(
        args.env_id,
        args.steps,
        args.out,
        checkpoint_every=args.checkpoint_every,
        seed=args.seed,
        eval_episodes=args.eval_episodes,
        progress=not args.no_progress,
    )
    if records:
        best = max(records, key=lambda record: record["mean_return"])
        print(
            f"{args.out}: {len(records)} checkpoints, last {records[-1]['steps']} steps "
            f"(return {records[-1]['mean_return']:.1f}), best {best['steps']} steps (return {best['mean_return']:.1f})"
        )
    return 0


def _cmd_behavior_export_actor(args: argparse.Namespace) -> int:
    from sb3_adr.datasets.run_folder import export_actor

    command = f"sb3-adr behavior export-actor {args.zip} --out {args.out}"
    info = export_actor(args.zip, args.out, note={"command": command})
    print(json.dumps(info, indent=2))
    return 0


def _add_behavior(subparsers: argparse._SubParsersAction) -> None:
    behavior = subparsers.add_parser("behavior", help="train and export SB3 SAC behaviour policies")
    commands = behavior.add_subparsers(dest="behavior_command", metavar="COMMAND", required=True)

    train = commands.add_parser(
        "train",
        help="train (or resume) SB3 SAC with default hyperparameters, checkpointing into --out",
        description="Train SB3 SAC (default hyperparameters) on ENV_ID. Every --checkpoint-every steps: save "
        "sac_<steps>.zip, evaluate (deterministic) into checkpoints.jsonl, write the new replay rows as "
        "replay_<start>_<end>.npz. Run the same command again to resume a killed run.",
    )
    train.add_argument("env_id", metavar="ENV_ID", help="Gymnasium env id, e.g. Walker2d-v5")
    train.add_argument("--steps", type=_positive_int, required=True, help="total environment steps")
    train.add_argument("--out", required=True, help="run folder (resumed if it already holds a run)")
    train.add_argument("--checkpoint-every", type=_positive_int, default=20_000, help="steps between checkpoints")
    train.add_argument("--seed", type=int, default=0, help="seed of SAC and the environment")
    train.add_argument("--eval-episodes", type=_positive_int, default=10, help="evaluation episodes per checkpoint")
    train.add_argument("--threads", type=_positive_int, default=1, help="torch threads")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    train.set_defaults(func=_cmd_behavior_train)

    export = commands.add_parser(
        "export-actor",
        help="save the actor of a SAC zip as plain tensors (+ a JSON note)",
        description="Extract the actor network (latent_pi, mu, log_std) of an SB3 SAC zip into a torch file "
        "loadable with weights_only=True, and write a JSON note next to it.",
    )
    export.add_argument("zip", metavar="ZIP", help="path of a sac_<steps>.zip")
    export.add_argument("--out", required=True, help="output .pt file")
    export.set_defaults(func=_cmd_behavior_export_actor)


def _make_and_list(maker: Any, *args: Any, force: bool, **kwargs: Any) -> int:
    """Run a dataset maker and print the ids it returns, marking those that were there already.

    The makers keep an existing dataset unless ``--force`` (nothing made earlier is overwritten), so options such as
    ``--size`` do not apply to it: say so rather than print it as if it had just been made.
    """
    from sb3_adr.datasets.writer import datasets_root

    root = None if force else datasets_root()
    existing = (
        set() if root is None else {p.parent.relative_to(root).as_posix() for p in root.rglob("data") if p.is_dir()}
    )
    for kind, dataset_id in maker(*args, force=force, **kwargs).items():
        kept = (
            "  (already there: kept as it was; --force remakes it with these options)" if dataset_id in existing else ""
        )
        print(f"{kind}: {dataset_id}{kept}")
    return 0


def _cmd_datasets_make(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sb3_adr.datasets.make import DATASET_KINDS, make_datasets, recorded_dataset_version

    _set_threads(args.threads)
    only = None
    if args.only:
        only = [kind.strip() for kind in args.only.split(",") if kind.strip()]
        unknown = sorted(set(only) - set(DATASET_KINDS))
        if unknown:
            raise SystemExit(f"--only: unknown dataset kind(s) {unknown}; choose from {', '.join(DATASET_KINDS)}")
    recorded = recorded_dataset_version(args.from_dir, args.env_id)
    if args.version is None and recorded is not None and not args.portable:  # (--portable refuses to guess)
        print(f"--version {recorded}, from the run folder's name ({Path(args.from_dir).name})", flush=True)
    return _make_and_list(
        make_datasets,
        args.env_id,
        args.from_dir,
        size=args.size,
        prefix=args.prefix,
        medium_fraction=args.medium_fraction,
        force=args.force,
        seed=args.seed,
        ref_episodes=args.ref_episodes,
        only=only,
        progress=not args.no_progress,
        version=args.version,
        portable=args.portable,
    )


def _cmd_datasets_embedded(args: argparse.Namespace) -> int:
    from sb3_adr.datasets.embedded import make_embedded_datasets

    _set_threads(args.threads)
    return _make_and_list(
        make_embedded_datasets,
        prefix=args.prefix,
        size=args.size,
        seed=args.seed,
        force=args.force,
        ref_episodes=args.ref_episodes,
        progress=not args.no_progress,
    )


def _cmd_datasets_synthetic(args: argparse.Namespace) -> int:
    from sb3_adr.datasets.synthetic import make_synthetic_datasets

    return _make_and_list(
        make_synthetic_datasets,
        args.env_id,
        episodes=args.episodes,
        prefix=args.prefix,
        seed=args.seed,
        force=args.force,
        noise=args.noise,
        ref_episodes=args.ref_episodes,
        progress=not args.no_progress,
    )


def _csv(text: str | None) -> list[str] | None:
    return None if text is None else [item.strip() for item in text.split(",") if item.strip()]


def _cmd_datasets_adroit(args: argparse.Namespace) -> int:
    from sb3_adr.datasets.adroit import make_adroit_datasets

    _set_threads(args.threads)
    return _make_and_list(
        make_adroit_datasets,
        args.from_dir,
        tasks=_csv(args.tasks),
        kinds=_csv(args.only),
        size=args.size,
        bc_steps=args.bc_steps,
        prefix=args.prefix,
        force=args.force,
        seed=args.seed,
        progress=not args.no_progress,
    )


def _cmd_datasets_list(args: argparse.Namespace) -> int:
    from sb3_adr.datasets.info import format_table, list_datasets

    rows = list_datasets(prefix=args.prefix)
    if args.json:
        print(json.dumps(rows, indent=2))
    elif rows:
        print(format_table(rows))
    else:
        print("no local Minari datasets" + (f" under {args.prefix!r}" if args.prefix else ""))
    return 0


def _cmd_datasets_info(args: argparse.Namespace) -> int:
    from sb3_adr.datasets.info import dataset_info, format_info

    info = dataset_info(args.dataset_id)
    print(json.dumps(info, indent=2) if args.json else format_info(info))
    return 0


def _add_common_make_args(parser: argparse.ArgumentParser, prefix: str) -> None:
    parser.add_argument("--prefix", default=prefix, help="namespace of the dataset ids")
    parser.add_argument("--force", action="store_true", help="overwrite existing datasets with the same ids")
    parser.add_argument("--seed", type=int, default=0, help="base seed of the rollouts")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def _add_datasets(subparsers: argparse._SubParsersAction) -> None:
    from sb3_adr.datasets.embedded import DEFAULT_EMBEDDED_SIZE
    from sb3_adr.datasets.synthetic import SYNTHETIC_ENVS

    datasets = subparsers.add_parser("datasets", help="make, list and inspect local Minari datasets")
    commands = datasets.add_subparsers(dest="datasets_command", metavar="COMMAND", required=True)

    make = commands.add_parser(
        "make",
        help="make <prefix>/<env>/{random,medium,medium-replay,medium-expert,expert}-v<N> from a behaviour run",
        description="D4RL recipe: expert = best checkpoint (recorded return), medium = checkpoint nearest "
        "--medium-fraction of the expert's return, medium-replay = replay rows up to the medium checkpoint, "
        "medium-expert = medium + expert, random = uniform actions. Actions from the stochastic policy. "
        "ref_min_score / ref_max_score = mean return of the random / expert policy over --ref-episodes episodes.",
    )
    make.add_argument("env_id", metavar="ENV_ID", help="Gymnasium env id, e.g. Hopper-v5")
    make.add_argument("--from", dest="from_dir", required=True, help="behaviour run folder (sac_*.zip, ...)")
    make.add_argument("--size", type=_positive_int, default=1_000_000, help="transitions per rolled-out dataset")
    make.add_argument("--medium-fraction", type=_fraction, default=1 / 3, help="medium = this fraction of expert")
    make.add_argument("--ref-episodes", type=_positive_int, default=100, help="episodes behind the ref scores")
    make.add_argument("--only", default=None, help="comma-separated subset, e.g. medium,expert")
    make.add_argument("--threads", type=_positive_int, default=1, help="torch threads")
    make.add_argument(
        "--version",
        type=_non_negative_int,
        default=None,
        help="the -vN of the ids; a new one for datasets from another behaviour run (an id names one dataset). "
        "Default: the N of a run folder named ENV_ID-vN (benchmarks/behavior/Walker2d-v5-v1: 1), else 0",
    )
    make.add_argument(
        "--portable",
        action="store_true",
        help="actions that do not depend on this CPU's numpy/BLAS kernels (3-4x slower forward pass; other data "
        "than without it, so use a new --version)",
    )
    _add_common_make_args(make, "local")
    make.set_defaults(func=_cmd_datasets_make)

    embedded = commands.add_parser(
        "embedded",
        help="make small hopper datasets from the actor weights shipped with the package (no download)",
        description="Roll out the Hopper-v5 expert/medium actors shipped in sb3_adr/datasets/weights into "
        "<prefix>/hopper/{random,medium,expert,medium-expert}-v0.",
    )
    embedded.add_argument("--size", type=_positive_int, default=DEFAULT_EMBEDDED_SIZE, help="transitions per dataset")
    embedded.add_argument("--ref-episodes", type=_positive_int, default=10, help="episodes behind the ref scores")
    embedded.add_argument("--threads", type=_positive_int, default=1, help="torch threads")
    _add_common_make_args(embedded, "embedded")
    embedded.set_defaults(func=_cmd_datasets_embedded)

    synthetic = commands.add_parser(
        "synthetic",
        help="make small synthetic Adroit / Kitchen datasets from scripted and noisy policies",
        description="Scripted controllers (and noisy versions of them) for AdroitHandDoor-v1 and FrankaKitchen-v1, "
        "written under synthetic/<env>/...: NOT the human/cloned D4RL data.",
    )
    synthetic.add_argument("env_id", metavar="ENV_ID", help="AdroitHandDoor-v1 or FrankaKitchen-v1")
    per_env = [(config["name"], config["episodes"], config["noise"]) for config in SYNTHETIC_ENVS.values()]
    default_episodes = ", ".join(f"{n} {name}" for name, n, _ in per_env)
    default_noise = ", ".join(f"{x} {name}" for name, _, x in per_env)
    synthetic.add_argument(
        "--episodes", type=_positive_int, default=None, help=f"episodes per dataset (default: {default_episodes})"
    )
    synthetic.add_argument(
        "--noise", type=float, default=None, help=f"std of the Gaussian action noise (default: {default_noise})"
    )
    synthetic.add_argument(
        "--ref-episodes",
        type=_positive_int,
        default=10,
        help="episodes behind the random and scripted returns written into the description (the reference scores "
        "are D4RL's fixed ones)",
    )
    _add_common_make_args(synthetic, "synthetic")
    synthetic.set_defaults(func=_cmd_datasets_synthetic)

    from sb3_adr.datasets.adroit import ADROIT_KINDS, ADROIT_TASKS, D4RL_EXPERT_EPISODES, DEFAULT_BC_STEPS

    adroit = commands.add_parser(
        "adroit",
        help="make D4RL's Adroit datasets (door human / expert / cloned, hammer / pen / relocate expert) from the DAPG "
        "release",
        description="Read a copy of the DAPG release (aravindr93/hand_dapg; every file checked by sha256, pickles read "
        "with an allow-list unpickler that runs none of their code) and write <prefix>/door/{human,expert,cloned}-v0 "
        "and <prefix>/{hammer,pen,relocate}/expert-v0 in the gymnasium-robotics v1 envs, with D4RL's recipe and "
        "reference scores: human = the 25 door demonstrations replayed from their initial states, expert = the DAPG "
        "policies' noisy rollouts, cloned = rollouts of a BC policy trained on the demonstrations mixed 50-50 with "
        "them.",
    )
    adroit.add_argument("--from", dest="from_dir", required=True, help="folder with the DAPG release's pickles")
    adroit.add_argument(
        "--tasks", default=",".join(ADROIT_TASKS), help="comma-separated subset of the tasks, e.g. door,pen"
    )
    adroit.add_argument(
        "--only",
        default=None,
        help=f"comma-separated subset of {','.join(ADROIT_KINDS)}, e.g. expert. Default: every kind of each task "
        "(door: human, expert, cloned; hammer, pen, relocate: expert, as the release has door demonstrations only)",
    )
    adroit.add_argument(
        "--size",
        type=_positive_int,
        default=D4RL_EXPERT_EPISODES,
        help="EPISODES per expert dataset, and the episodes' worth of transitions of cloned (D4RL's size)",
    )
    adroit.add_argument(
        "--bc-steps", type=_positive_int, default=DEFAULT_BC_STEPS, help="updates of cloned's behaviour-cloning policy"
    )
    adroit.add_argument("--threads", type=_positive_int, default=1, help="torch threads")
    _add_common_make_args(adroit, "local")
    adroit.set_defaults(func=_cmd_datasets_adroit)

    listing = commands.add_parser("list", help="list local Minari datasets", description="List local datasets.")
    listing.add_argument("--prefix", default=None, help="only ids under this namespace, e.g. local/hopper")
    listing.add_argument("--json", action="store_true", help="print JSON")
    listing.set_defaults(func=_cmd_datasets_list)

    info = commands.add_parser(
        "info",
        help="sizes, episodes, returns and reference scores of a local dataset",
        description="Print what a local Minari dataset holds.",
    )
    info.add_argument("dataset_id", metavar="ID", help="Minari dataset id, e.g. local/hopper/medium-v0")
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_cmd_datasets_info)


def _cmd_weights(args: argparse.Namespace) -> int:
    from sb3_adr.weight_export import export_model_weights

    export_model_weights(args.model, args.out)
    return 0


def _add_weights(subparsers: Any) -> None:
    weights = subparsers.add_parser(
        "weights",
        help="write the density weights of a saved model, per transition, and how they rank the episodes",
        description=(
            "Write model.weight_table() (source, episode id, step, episode return, W, coefficient for every "
            "transition of D) as CSV, print how the mean W of each episode of D^ ranks the episodes by their "
            "return, and draw the histograms of W on D^ and D* beside the CSV (FILE with .png)."
        ),
    )
    weights.add_argument("model", metavar="MODEL", help="a model saved by ADR.save (its datasets must be local)")
    weights.add_argument("--out", required=True, metavar="FILE", help="the CSV file to write")
    weights.set_defaults(func=_cmd_weights)


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows each option's default, except where there is none to show: a required option, or a ``None`` default
    (whose help text says what it stands for)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.required or action.default is None:
            return action.help
        return super()._get_help_string(action)


class _Parser(argparse.ArgumentParser):
    """An argument parser whose ``--help`` shows the defaults; sub-commands are made of the same class."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", DefaultsHelpFormatter)
        super().__init__(*args, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sb3-adr`` (subcommands ``behavior``, ``datasets`` and ``weights``)."""
    parser = _Parser(
        prog="sb3-adr",
        description="ADR tooling: SB3 SAC behaviour policies and local Minari datasets made with the D4RL recipe.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    _add_behavior(subparsers)
    _add_datasets(subparsers)
    _add_weights(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sb3-adr`` console script.

    :param argv: arguments (default: ``sys.argv[1:]``)
    :return: exit status
    """
    from sb3_adr.data import DatasetNotFoundError
    from sb3_adr.datasets.dapg import UnsafePickleError

    args = build_parser().parse_args(argv)
    try:
        status = int(args.func(args) or 0)
        sys.stdout.flush()  # inside the try: a closed pipe shows here, not as a traceback at exit
        return status
    except BrokenPipeError:  # the reader (`grep -q`, `head`) stopped reading: not an error of the command
        # Python's own recipe (docs of `signal`, "Note on SIGPIPE"): point stdout at devnull so that the flush
        # at exit does not raise a second time, and exit 1, as Python does on EPIPE.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except DatasetNotFoundError as error:  # what this machine offers instead, not the data layer's generic hint
        from sb3_adr.datasets.advice import advice_for

        try:
            advice = advice_for(error)
        except Exception as advice_error:  # looking around must never hide the error itself
            advice = f"{error.hint} (no advice: {type(advice_error).__name__}: {advice_error})"
        print(f"sb3-adr: error: {error.summary}\n{advice}", file=sys.stderr)
        return 2
    except (FileExistsError, FileNotFoundError, ValueError, UnsafePickleError) as error:
        print(f"sb3-adr: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
