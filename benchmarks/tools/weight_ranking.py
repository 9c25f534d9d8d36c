"""How well the density weight W ranks the episodes of D^ by the return it never saw, per task, from the estimator
pairs a benchmark saved (``<out>/density/*.pt`` and their ``.weights.pt``; no training, W is not recomputed).

    python benchmarks/tools/weight_ranking.py results/beyond [--markdown] [--pairs GLOB]

For each estimator pair: Spearman's rank correlation between an episode's mean -W and its return
(``sb3_adr.weight_export.episode_ranking``, as ``sb3-adr weights`` reports it for a saved model), and the mean
return of the 10% of D^'s episodes W ranks most expert-like against the mean return of all of D^'s episodes.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np
import torch

from sb3_adr import ADR
from sb3_adr.weight_export import episode_ranking, spearman


def ranking(density_path: Path) -> dict:
    """The ranking of one saved estimator pair, on the data its info file names."""
    info = json.loads(density_path.with_suffix(".json").read_text())
    dataset, demonstrations, n_demos, *noise = info["ids"]  # noise: a robustness run's w on D*'s actions
    settings = info.get("density_settings", {})  # the estimators' shape: the model must be built like them
    model = ADR("MlpPolicy", None, dataset=dataset, demonstrations=demonstrations, n_demos=n_demos,
                density_estimator=settings.get("density_estimator", "vqvae"),
                density_kwargs=settings.get("density_kwargs", {}), density_from=density_path, device="cpu",
                demonstrations_action_noise=noise[0] if noise else 0.0,
                seed=int(re.search(r"__s(\d+)(?=__|$)", density_path.stem).group(1)))  # fmt: skip
    weights_path = density_path.with_suffix(".weights.pt")
    if not weights_path.exists():
        raise FileNotFoundError(f"{weights_path}: this pair's W is not saved (run_all.py saves it beside the pair).")
    model.density_weights = torch.load(weights_path, weights_only=True)["density_weights"]
    table = model.weight_table()
    episodes = episode_ranking(table)
    rows = table["source"] == "dataset"
    ids, lengths = np.unique(table["episode_id"][rows], return_counts=True)
    length_of = dict(zip(ids.tolist(), lengths.tolist()))
    top = max(1, len(episodes["episode_return"]) // 10)
    return {
        "pair": density_path.stem,
        "dataset": dataset,
        "n_demos": n_demos,
        "episodes": len(episodes["episode_return"]),
        "rank_correlation": episodes["rank_correlation"],
        # is the ranking only one of length (short episodes are mostly start states, shared with D*)?
        "length_correlation": spearman(
            -episodes["mean_density_weight"], [length_of[i] for i in episodes["episode_id"].tolist()]
        ),
        "top_tenth_return": float(np.mean(episodes["episode_return"][:top])),
        "mean_return": float(np.mean(episodes["episode_return"])),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, help="a run_all.py output folder (it holds density/)")
    parser.add_argument("--markdown", action="store_true", help="one table row per pair instead of JSON lines")
    parser.add_argument(
        "--pairs", default="*", help="only the pairs whose name matches (e.g. '*hopper-medium-expert*')"
    )
    args = parser.parse_args(argv)
    paths = sorted(p for p in (args.out / "density").glob(f"{args.pairs}.pt") if not p.name.endswith(".weights.pt"))
    if args.markdown:
        print("| estimator pair | D^ | n_demos | episodes | Spearman(-mean W, return) | Spearman(-mean W, length) "
              "| top 10% return | mean return |")  # fmt: skip
        print("|---|---|---|---|---|---|---|---|")
    for path in paths:
        row = ranking(path)
        if args.markdown:
            print(f"| {row['pair']} | {row['dataset']} | {row['n_demos']} | {row['episodes']} | "
                  f"{row['rank_correlation']:.2f} | {row['length_correlation']:.2f} | "
                  f"{row['top_tenth_return']:.0f} | {row['mean_return']:.0f} |")  # fmt: skip
        else:
            print(json.dumps(row))


if __name__ == "__main__":
    main()
