"""benchmarks/tools/codebook_usage.py: the VQ-VAE codebooks' usage and the AUC of W of saved estimator pairs.

Apart from tests/test_benchmarks.py, whose module-scoped fixture points MINARI_DATASETS_PATH at its own tiny
datasets: these tests read the session's (``hopper_ids``)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks" / "tools"))

import codebook_usage  # noqa: E402


def test_codebook_usage_reads_a_saved_pair_and_its_saved_weights(hopper_ids, tmp_path):
    """benchmarks/tools/codebook_usage.py: the saved estimators' codebook usage, and the AUC of the saved W (read, not
    recomputed: weights written to order D* below D^ give 1, reversed 0)."""
    from sb3_adr import ADR
    from tests.conftest import SMALL

    dataset, demos = hopper_ids
    model = ADR("MlpPolicy", None, dataset=dataset, demonstrations=demos, n_demos=3, **SMALL)
    model.pretrain_density()
    path = tmp_path / "out" / "density" / "pair.pt"
    path.parent.mkdir(parents=True)
    model.save_density(path)
    settings = {"density_estimator": "vqvae", "density_kwargs": SMALL["density_kwargs"]}
    path.with_suffix(".json").write_text(json.dumps({"ids": [dataset, demos, 3], "density_settings": settings}))
    data = model.training_data()
    for demonstrations_weight, expected_auc in ((-1.0, 1.0), (1.0, 0.0)):
        weights = torch.zeros(len(data))
        weights[slice(*data.rows("expert"))] = demonstrations_weight
        torch.save({"density_weights": weights}, path.with_suffix(".weights.pt"))
        row = codebook_usage.saved_pair(path)
        assert row["auc"] == expected_auc and row["usage"] == model.codebook_usage()
    table = codebook_usage.markdown([row])
    assert table.count("\n") == 5 and table.count("| pair |") == 1 and "| P^ | D* |" in table


def test_codebook_usage_reads_only_the_pairs_asked_for(tmp_path, capsys):
    """``--pairs GLOB`` reads no pair it does not match (a broken one here: reading it would fail)."""
    (tmp_path / "density").mkdir()
    (tmp_path / "density" / "other-task__s0.pt").write_bytes(b"not a pair")
    codebook_usage.main([str(tmp_path), "--pairs", "*this-task*"])
    assert capsys.readouterr().out.strip() == ""


def test_codebook_usage_trains_a_default_and_a_restarting_pair(hopper_ids, capsys):
    dataset, demos = hopper_ids
    codebook_usage.main(["--train", dataset, demos, "--n-demos", "3", "--steps", "20"])
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [row["pair"] for row in rows] == ["default", "codebook_reset"]
    for row in rows:
        assert 0.0 <= row["auc"] <= 1.0 and row["density_wall_s"] > 0
        assert 1 <= row["usage"]["expert"]["dataset"]["codes_used"] <= 256
