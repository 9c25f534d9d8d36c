"""``sb3-adr weights``: the weight table as CSV, the episode ranking by mean W, the figure."""

import csv

import numpy as np
import pytest

from sb3_adr import ADR, cli
from sb3_adr.weight_export import COLUMNS, episode_ranking, separation_auc, spearman
from tests.conftest import SMALL


def test_spearman_is_one_for_the_same_order_and_handles_ties():
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 1, 2], [5, 5, 9]) == pytest.approx(1.0)
    assert spearman([1, 1, 2], [1, 2, 3]) == pytest.approx(np.sqrt(3) / 2)  # tied values share their mean rank
    assert np.isnan(spearman([1, 1], [2, 3]))


def test_separation_auc_counts_pairs_where_the_demonstration_has_the_lower_weight():
    assert separation_auc([-3.0, -2.0], [1.0, 2.0, 5.0]) == 1.0  # every D* row below every D^ row
    assert separation_auc([4.0, 9.0], [1.0, 2.0]) == 0.0
    assert separation_auc([1.0, 1.0], [1.0]) == 0.5  # ties count one half
    assert np.isnan(separation_auc([], [1.0]))
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=40).round(1), rng.normal(0.5, size=60).round(1)  # rounded: many ties
    brute = np.mean([(a < b) + 0.5 * (a == b) for a in x for b in y])
    assert separation_auc(x, y) == pytest.approx(brute)


def test_episodes_are_ranked_by_mean_weight_most_expert_like_first():
    table = {
        "source": np.array(["dataset"] * 4 + ["demonstrations"]),
        "episode_id": np.array([0, 0, 1, 1, 7]),
        "episode_return": np.array([5.0, 5.0, 50.0, 50.0, 99.0]),
        "density_weight": np.array([3.0, 5.0, -1.0, 1.0, -4.0]),
    }
    ranking = episode_ranking(table)
    assert ranking["episode_id"].tolist() == [1, 0] and ranking["mean_density_weight"].tolist() == [0.0, 4.0]
    assert ranking["episode_return"].tolist() == [50.0, 5.0] and ranking["rank_correlation"] == pytest.approx(1.0)


def _saved_model(hopper_ids, path, objective: str, updates: int) -> ADR:
    """A model of ``objective`` trained for ``updates`` updates and saved to ``path`` (``.zip`` added)."""
    dataset, demos = hopper_ids
    model = ADR("MlpPolicy", "Hopper-v5", dataset=dataset, demonstrations=demos, objective=objective, **SMALL)
    model.learn(updates, log_interval=updates)
    model.save(path)
    return model


def test_the_weights_command_writes_every_transition_and_the_figure(hopper_ids, tmp_path, capsys):
    model = _saved_model(hopper_ids, tmp_path / "m", "anchored", 5)
    assert cli.main(["weights", str(tmp_path / "m.zip"), "--out", str(tmp_path / "w.csv")]) == 0
    with open(tmp_path / "w.csv") as file:
        rows = list(csv.reader(file))
    assert tuple(rows[0]) == COLUMNS and len(rows) == 1 + len(model.training_data())
    table = model.weight_table()
    for index, name in enumerate(COLUMNS):  # every column holds the model's values, in its place
        column = [row[index] for row in rows[1:]]
        if table[name].dtype.kind in "fiu":
            np.testing.assert_allclose(np.array(column, dtype=float), table[name], rtol=1e-6)
        else:
            assert column == [str(value) for value in table[name]]
    out = capsys.readouterr().out
    assert "rank correlation of -mean W with the episode return" in out
    on_dataset = table["density_weight"][table["source"] == "dataset"]
    assert f"W on dataset: mean {on_dataset.mean():.3f}, median {np.median(on_dataset):.3f}" in out
    assert (tmp_path / "w.png").stat().st_size > 0
    assert cli.main(["weights", str(tmp_path / "m.zip"), "--out", str(tmp_path / "w.png")]) == 0
    assert (tmp_path / "w_weights.png").stat().st_size > 0  # the table keeps the name it was given


def test_the_weights_command_says_when_the_objective_has_no_density_weight(hopper_ids, tmp_path, capsys):
    _saved_model(hopper_ids, tmp_path / "bc", "unweighted", 2)
    assert cli.main(["weights", str(tmp_path / "bc.zip"), "--out", str(tmp_path / "bc.csv")]) == 0
    out = capsys.readouterr().out
    assert "uses no density weight W: no histogram, no ranking" in out and "rank correlation" not in out
    assert (tmp_path / "bc.csv").exists() and not (tmp_path / "bc.png").exists()
