"""benchmarks/throughput.py (and tools/compile_check.py) on tiny sizes: the JSON they print has every rate, finite;
tools/determinism_check.py's stages, on tiny data.

The numbers themselves are measured, not tested (docs/performance.md); what is tested is that the scripts run
and that their projections are the arithmetic they claim.
"""

import importlib.util
import math
import sys
from pathlib import Path

import pytest

BENCH_DIR = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    sys.path.insert(0, str(BENCH_DIR))
    path = BENCH_DIR / f"{name}.py" if name == "throughput" else BENCH_DIR / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"{name}_under_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


TINY = [
    "--obs-dim", "5", "--act-dim", "2", "--dataset-size", "3000", "--demo-size", "200", "--density-iters", "3",
    "--weight-samples", "500", "--policy-updates", "30", "--reference-density-iters", "2",
    "--reference-policy-iters", "4", "--repeats", "1",
]  # fmt: skip


@pytest.mark.parametrize("extra", [[], ["--precision", "bfloat16", "--ade-update", "joint", "--stack-seeds", "2"]])
def test_throughput_reports_every_phase_and_the_ratios(extra, capsys):
    throughput = _load("throughput")
    result = throughput.main([*TINY, *extra])
    ours, reference = result["ours"], result["reference"]
    for key in ("density_iters_per_s", "weight_samples_per_s", "policy_updates_per_s", "projected_paper_budget_s"):
        assert math.isfinite(ours[key]) and ours[key] > 0, key
    assert ours["projected_paper_budget_s"] == pytest.approx(
        ours["density_projected_s"] + ours["weights_projected_s"] + ours["policy_projected_s"]
    )
    assert result["speedup"]["policy"] == pytest.approx(
        ours["policy_updates_per_s"] / reference["policy_updates_per_s"]
    )
    if "--stack-seeds" in extra:
        assert ours["stacked_seeds"] == 2 and ours["stacked_policy_updates_per_s_per_seed"] > 0
        assert "policy_stacked_per_seed" in result["speedup"]
    assert '"ours"' in capsys.readouterr().out  # the JSON is printed


def test_throughput_times_objectives_beside_bc_in_the_same_run():
    throughput = _load("throughput")
    result = throughput.main([*TINY, "--no-reference", "--repeats", "2", "--objectives", "anchored", "dwbc"])
    objectives = result["objectives"]
    assert set(objectives["objective_updates_per_s"]) == {"unweighted", "anchored", "dwbc"}
    assert objectives["objective_cost_per_update_vs_bc"]["unweighted"] == pytest.approx(1.0)
    repeats = objectives["objective_repeats"]
    expected = sorted(b / a for a, b in zip(repeats["anchored"], repeats["unweighted"]))
    assert objectives["objective_cost_per_update_vs_bc"]["anchored"] == pytest.approx(sum(expected) / 2)
    # and 4 seeds of each stacked, timed in the same turns (DWBC with its discriminators)
    stacked, gain = objectives["objective_stacked_repeats"], objectives["objective_stacking_gain"]
    assert set(gain) == {"unweighted", "anchored", "dwbc"} and all(len(v) == 2 for v in stacked.values())
    expected = sorted(s / r for s, r in zip(stacked["dwbc"], repeats["dwbc"]))
    assert gain["dwbc"] == pytest.approx(sum(expected) / 2)


@pytest.mark.slow
def test_compile_check_runs_both_variants(monkeypatch, capsys):
    compile_check = _load("compile_check")
    monkeypatch.setattr(sys, "argv", ["compile_check.py", "--updates", "5", "--repeats", "1"])
    compile_check.main()
    assert '"compiled_updates_per_s"' in capsys.readouterr().out


def test_determinism_check_finds_one_threaded_same_seed_models_identical(hopper_ids):
    import torch as th

    check = _load("determinism_check")
    data = {"dataset": hopper_ids[0], "demonstrations": hopper_ids[1], "n_demos": 2}
    th.set_num_threads(1)  # as conftest sets it: the setting under which identity is claimed
    first, second = (check.train_stages(0, 5, 20, **data) for _ in range(2))
    assert list(first) == [
        "initial policy",
        "expert estimator",
        "sub-optimal estimator",
        "density weights W",
        "trained policy",
    ]
    assert all(check.difference(first[stage], second[stage]) == (True, 0.0) for stage in first)
    other = check.train_stages(1, 5, 20, **data)
    assert check.difference(first["trained policy"], other["trained policy"])[0] is False  # the check can tell
