"""Steps per second of each ADR phase, beside the public code's loop structure measured in the same run.

    python benchmarks/throughput.py                      # Hopper-sized data (obs 11, act 3, 1M + 5k)
    python benchmarks/throughput.py --obs-dim 17 --act-dim 6 --dataset-size 2000000 --memory
    python benchmarks/throughput.py --no-reference --objectives anchored dwbc iswbc   # cost per update vs BC

Prints one JSON object: our phases (estimator pretraining in iterations/s, both estimators; weight computation
in samples/s; policy updates/s, alone and per seed with ``--stack-seeds`` seeds trained as one batched model),
the same for ``benchmarks/tools/reference_loop.py`` (the public code's structure: estimators re-run on every batch, an
actor update every 2nd iteration), the projected wall time of the paper's budget (1e5 estimator iterations, W for
all of D, 5e5 policy updates) for both, their ratios, and with ``--memory`` the peak resident memory of a process
that holds the dataset for training (measured in a fresh
subprocess so nothing else counts). Rates are medians over ``--repeats`` after a warm-up.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

PAPER_DENSITY_ITERS = 100_000
PAPER_POLICY_UPDATES = 500_000


def synthetic_model(obs_dim: int, act_dim: int, dataset_size: int, demo_size: int, device: str, **kwargs: Any):
    """An ADR on random arrays of the given sizes (no Minari, no env): what is timed is the algorithm only."""
    from gymnasium import spaces
    from stable_baselines3.common.logger import configure

    from sb3_adr import ADR
    from sb3_adr.data import TransitionSet

    rng = np.random.default_rng(0)

    def transitions(n: int) -> TransitionSet:
        obs = rng.normal(size=(n, obs_dim)).astype(np.float32)
        actions = rng.uniform(-1, 1, size=(n, act_dim)).astype(np.float32)
        return TransitionSet(obs, actions, np.zeros(1), np.array([n]), "synthetic")

    kwargs.setdefault("seed", 0)  # the data above does not depend on it: seeds of one task share it
    model = ADR(env=None, _init_setup_model=False, device=device, density_log_interval=10**9, **kwargs)
    model.observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    model.action_space = spaces.Box(-1.0, 1.0, (act_dim,), np.float32)
    model.dataset_observation_space = model.observation_space
    model._data = {"suboptimal": transitions(dataset_size), "expert": transitions(demo_size)}
    model._setup_model()
    model.set_logger(configure(None, []))
    return model


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        th.cuda.synchronize()


def _median_rate(run, count: int, repeats: int, device: str) -> tuple[float, list[float]]:
    rates = []
    for _ in range(repeats):
        _sync(device)
        start = time.perf_counter()
        run()
        _sync(device)
        rates.append(count / (time.perf_counter() - start))
    return statistics.median(rates), rates


def measure_ours(args: argparse.Namespace) -> dict[str, Any]:
    """Rates of our three phases on synthetic data of the given sizes."""
    model = synthetic_model(
        args.obs_dim,
        args.act_dim,
        args.dataset_size,
        args.demo_size,
        args.device,
        density_steps=args.density_iters,
        density_precision=args.precision,
        density_estimator=args.density_estimator,
        ade_update=args.ade_update,
    )
    model.density_steps = 10
    model.pretrain_density()  # warm-up
    model.density_steps = args.density_iters
    density_rate, density_rates = _median_rate(model.pretrain_density, args.density_iters, args.repeats, args.device)
    obs, actions = (
        model.training_data().observations[: args.weight_samples],
        model.training_data().actions[: args.weight_samples],
    )
    weight_rate, weight_rates = _median_rate(
        lambda: model.density_weight(obs, actions), len(actions), args.repeats, args.device
    )
    model.learn(200, log_interval=10**9)  # warm-up (also computes W for all of D once)
    policy_rate, policy_rates = _median_rate(
        lambda: model.learn(args.policy_updates, log_interval=10**9), args.policy_updates, args.repeats, args.device
    )
    stacked = measure_stacked(args, model) if args.stack_seeds > 1 else {}
    n_all = args.dataset_size + args.demo_size
    phases = {
        "density_projected_s": PAPER_DENSITY_ITERS / density_rate,
        "weights_projected_s": n_all / weight_rate,
        "policy_projected_s": PAPER_POLICY_UPDATES / policy_rate,
    }
    return {
        "density_iters_per_s": density_rate,
        "weight_samples_per_s": weight_rate,
        "policy_updates_per_s": policy_rate,
        **phases,
        "projected_paper_budget_s": sum(phases.values()),
        "repeats": {"density": density_rates, "weights": weight_rates, "policy": policy_rates},
        **stacked,
    }


def measure_objectives(args: argparse.Namespace) -> dict[str, Any]:
    """Policy updates/s of each of ``--objectives`` beside BC on D (``"unweighted"``) on the same data, the models
    taking turns repeat by repeat (so a noisy neighbour slows them alike), and each one's cost per update as a
    multiple of BC's (the median of the per-repeat ratios). With ``--stack-seeds`` S > 1, also S seeds of each
    stacked (``learn_stacked``) in the same turns: the per-seed rate and its gain over one run alone."""
    from sb3_adr import learn_stacked

    names = ["unweighted", *[name for name in args.objectives if name != "unweighted"]]
    sizes = (args.obs_dim, args.act_dim, args.dataset_size, args.demo_size, args.device)
    models = {name: synthetic_model(*sizes, objective=name, density_steps=10) for name in names}
    for model in models.values():
        model.learn(200, log_interval=10**9)  # warm-up; trains what the objective needs (10 steps) and its weights
    stacks = {}
    if args.stack_seeds > 1:
        for name in names:
            stacks[name] = [
                synthetic_model(*sizes, objective=name, density_steps=10, seed=seed) for seed in range(args.stack_seeds)
            ]
            learn_stacked(stacks[name], 200, log_interval=10**9)  # warm-up, as above
    rates: dict[str, list[float]] = {name: [] for name in names}
    stacked_rates: dict[str, list[float]] = {name: [] for name in stacks}
    for _ in range(args.repeats):
        for name, model in models.items():
            rates[name].append(_rate(partial(model.learn, args.policy_updates, log_interval=10**9), args))
            if name in stacks:
                train = partial(learn_stacked, stacks[name], args.policy_updates, log_interval=10**9)
                stacked_rates[name].append(_rate(train, args) * len(stacks[name]))
    ratios = {
        name: statistics.median(bc / rate for bc, rate in zip(rates["unweighted"], rates[name])) for name in names
    }
    result = {
        "objective_updates_per_s": {name: statistics.median(values) for name, values in rates.items()},
        "objective_cost_per_update_vs_bc": ratios,
        "objective_repeats": rates,
    }
    if stacks:
        result["objective_stacked_updates_per_s_per_seed"] = {n: statistics.median(v) for n, v in stacked_rates.items()}
        result["objective_stacking_gain"] = {
            name: statistics.median(s / r for s, r in zip(stacked_rates[name], rates[name])) for name in stacks
        }
        result["objective_stacked_repeats"] = stacked_rates
    return result


def _rate(train, args: argparse.Namespace) -> float:
    """``args.policy_updates`` divided by the seconds ``train()`` takes."""
    _sync(args.device)
    start = time.perf_counter()
    train()
    _sync(args.device)
    return args.policy_updates / (time.perf_counter() - start)


def measure_stacked(args: argparse.Namespace, first) -> dict[str, Any]:
    """Policy updates per second and per seed when ``--stack-seeds`` seeds train as one batched model.

    Fresh models with one estimator step each and ``first``'s W: the policy phase's cost does not depend on them.
    """
    from sb3_adr import learn_stacked

    models = []
    for seed in range(args.stack_seeds):
        model = synthetic_model(
            args.obs_dim, args.act_dim, args.dataset_size, args.demo_size, args.device, seed=seed, density_steps=1
        )
        model.pretrain_density()
        model.set_density_weights(first.density_weights)
        models.append(model)
    learn_stacked(models, 200, log_interval=10**9)  # warm-up
    rate, rates = _median_rate(
        lambda: learn_stacked(models, args.policy_updates, log_interval=10**9, reset_num_timesteps=False),
        args.policy_updates * len(models),
        args.repeats,
        args.device,
    )
    return {
        "stacked_seeds": len(models),
        "stacked_policy_updates_per_s_per_seed": rate,
        "stacked_policy_projected_s_per_seed": PAPER_POLICY_UPDATES / rate,
        "repeats_stacked_policy": rates,
    }


def measure_reference(args: argparse.Namespace) -> dict[str, Any]:
    path = Path(__file__).parent / "tools" / "reference_loop.py"
    spec = importlib.util.spec_from_file_location("reference_loop", path)
    module = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(module)
    result = module.measure_reference(
        obs_dim=args.obs_dim,
        act_dim=args.act_dim,
        dataset_size=args.dataset_size,
        demo_size=args.demo_size,
        density_iters=args.reference_density_iters,
        policy_iters=args.reference_policy_iters,
        repeats=args.repeats,
        device=args.device,
    )
    result.pop("config", None)
    return result


def peak_memory(args: argparse.Namespace) -> dict[str, Any]:
    """Peak RSS of a fresh process that builds the model, computes W for all of D and trains 100 updates."""
    code = (
        "import resource, sys, torch as th; sys.path.insert(0, 'benchmarks');"
        "from throughput import synthetic_model;"
        f"th.set_num_threads({args.threads});"
        f"m = synthetic_model({args.obs_dim}, {args.act_dim}, {args.dataset_size}, {args.demo_size}, "
        f"'{args.device}', density_steps=10, density_precision='{args.precision}', "
        f"density_estimator='{args.density_estimator}');"
        "m.pretrain_density(); m.learn(100, log_interval=10**9);"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)"
    )
    start = time.perf_counter()
    output = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    peak_kib = int(output.stdout.strip().splitlines()[-1])
    data_bytes = (args.dataset_size + args.demo_size) * (args.obs_dim + args.act_dim) * 4
    return {
        "peak_rss_mib": peak_kib / 1024,
        "dataset_float32_mib": data_bytes / 2**20,
        "transitions": args.dataset_size + args.demo_size,
        "wall_s": time.perf_counter() - start,
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--obs-dim", type=int, default=11)
    parser.add_argument("--act-dim", type=int, default=3)
    parser.add_argument("--dataset-size", type=int, default=1_000_000, help="|D^|")
    parser.add_argument("--demo-size", type=int, default=5_000, help="|D*| (5 episodes of 1000)")
    parser.add_argument("--density-iters", type=int, default=200)
    parser.add_argument("--weight-samples", type=int, default=50_000)
    parser.add_argument("--policy-updates", type=int, default=3_000)
    parser.add_argument("--reference-density-iters", type=int, default=100)
    parser.add_argument("--reference-policy-iters", type=int, default=200, help="iterations = 2x actor updates")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--precision", default="float32", choices=["float32", "bfloat16"])
    parser.add_argument(
        "--density-estimator", default="vqvae", choices=["vqvae", "vae"], help="ours; the reference loop uses a VAE"
    )
    parser.add_argument("--ade-update", default="separate", choices=["separate", "joint"], help="ADR ade_update")
    parser.add_argument(
        "--stack-seeds", type=int, default=4, help="also time the policy phase of this many seeds stacked (1: skip)"
    )
    parser.add_argument("--no-reference", action="store_true", help="skip the reference loop")
    parser.add_argument("--memory", action="store_true", help="also measure peak memory in a subprocess")
    parser.add_argument(
        "--objectives",
        nargs="*",
        default=[],
        help="also time these objectives' policy updates beside BC on D's, in turns (e.g. anchored dwbc iswbc)",
    )
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)
    result: dict[str, Any] = {
        "config": {**vars(args), "torch": th.__version__, "machine": platform.platform(), "date": time.ctime()},
        "ours": measure_ours(args),
    }
    if not args.no_reference:
        reference = measure_reference(args)
        ours = result["ours"]
        result["reference"] = reference
        result["speedup"] = {
            "density": ours["density_iters_per_s"] / reference["density_iters_per_s"],
            "policy": ours["policy_updates_per_s"] / reference["policy_updates_per_s"],
            "end_to_end": reference["projected_paper_budget_s"] / ours["projected_paper_budget_s"],
        }
        if "stacked_policy_updates_per_s_per_seed" in ours:
            per_seed = ours["stacked_policy_updates_per_s_per_seed"]
            result["speedup"]["policy_stacked_per_seed"] = per_seed / reference["policy_updates_per_s"]
    if args.objectives:
        result["objectives"] = measure_objectives(args)
    if args.memory:
        result["memory"] = peak_memory(args)
    result["config"]["max_rss_mib_this_process"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(result, indent=2))
    return result


if __name__ == "__main__":
    main()
