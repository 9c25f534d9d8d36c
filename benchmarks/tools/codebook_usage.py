"""How many codebook vectors the VQ-VAE estimators use on D* and D^, and how well W tells D* from D^.

    python benchmarks/tools/codebook_usage.py results/beyond [more output folders] [--markdown] [--pairs GLOB]
    python benchmarks/tools/codebook_usage.py --train DATASET DEMONSTRATIONS [--n-demos 5] [--steps 5000] [--seed 0]

The first form reads the estimator pairs a benchmark saved (``<out>/density/*.pt``, with their ``.json`` and
``.weights.pt``; nothing is trained or written): per pair and estimator (P* the expert one, P^ the sub-optimal
one) and data part, the codes used, the share of the most used code, the perplexity, the spread of the encoder
outputs and the posterior's KL to the prior (``ADR.codebook_usage``), and the AUC of the saved W
(``sb3_adr.weight_export.separation_auc``). The second trains one pair with the default codebook and one with
``codebook_reset=True`` (same seed, data and budget) and reports the same for both, with the training time.
Threads: ``torch.set_num_threads(1)``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from sb3_adr import ADR
from sb3_adr.weight_export import separation_auc

ROLES = (("expert", "P*"), ("suboptimal", "P^"))
PARTS = (("demonstrations", "D*"), ("dataset", "D^"))


def _auc(model: ADR) -> float:
    data, weights = model.training_data(), model.density_weights.cpu().numpy()
    return separation_auc(weights[slice(*data.rows("expert"))], weights[slice(*data.rows("suboptimal"))])


def _row(name: str, model: ADR) -> dict:
    return {"pair": name, "dataset": str(model.dataset), "usage": model.codebook_usage(), "auc": _auc(model)}


def saved_pair(density_path: Path) -> dict:
    """Codebook usage and W's AUC of one saved estimator pair, on the data its info file names."""
    info = json.loads(density_path.with_suffix(".json").read_text())
    dataset, demonstrations, n_demos = info["ids"]
    settings = info.get("density_settings", {})  # the estimators' shape: the model must be built like them
    model = ADR("MlpPolicy", None, dataset=dataset, demonstrations=demonstrations, n_demos=n_demos,
                density_estimator=settings.get("density_estimator", "vqvae"),
                density_kwargs=settings.get("density_kwargs", {}), density_from=density_path, device="cpu")  # fmt: skip
    weights_path = density_path.with_suffix(".weights.pt")
    if weights_path.exists():
        model.density_weights = torch.load(weights_path, weights_only=True)["density_weights"]
    else:
        model.compute_density_weights()
    return _row(density_path.stem, model)


def train_pairs(dataset: str, demonstrations: str, n_demos: int, steps: int, seed: int) -> list[dict]:
    """One pair with the default codebook and one with ``codebook_reset=True``, trained here."""
    rows = []
    for label, kwargs in (("default", {}), ("codebook_reset", {"codebook_reset": True})):
        model = ADR("MlpPolicy", None, dataset=dataset, demonstrations=demonstrations, n_demos=n_demos,
                    density_steps=steps, density_kwargs=kwargs, seed=seed, device="cpu",
                    density_log_interval=max(steps, 1))  # fmt: skip
        start = time.time()
        model.pretrain_density()
        wall_s = time.time() - start
        model.compute_density_weights()
        rows.append({**_row(label, model), "density_wall_s": wall_s})
    return rows


def markdown(rows: list[dict]) -> str:
    """One table row per pair, estimator and data part (the pair's AUC on its first row)."""
    lines = [
        "| estimator pair | estimator | on | codes used | top code share | perplexity | encoder spread "
        "| posterior KL (nats) | AUC of W (D* vs D^) |",
        "|---" * 9 + "|",
    ]
    for row in rows:
        name = row["pair"] + (f" (phase 1: {row['density_wall_s']:.0f} s)" if "density_wall_s" in row else "")
        for i, (role, role_name) in enumerate(ROLES):
            for j, (part, part_name) in enumerate(PARTS):
                u = row["usage"][role][part]
                first = i == 0 and j == 0
                auc = f"{row['auc']:.3f}" if first else ""
                lines.append(
                    f"| {name if first else ''} | {role_name} | {part_name} | {u['codes_used']} | "
                    f"{u['top_code_share']:.3f} | {u['perplexity']:.2f} | {u['encoder_spread']:.3g} | "
                    f"{u['posterior_kl']:.3g} | {auc} |"
                )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, nargs="*", help="run_all.py output folders (each holds density/)")
    parser.add_argument("--train", nargs=2, metavar=("DATASET", "DEMONSTRATIONS"), help="train both pairs here")
    parser.add_argument("--n-demos", type=int, default=5)
    parser.add_argument("--steps", type=int, default=5000, help="estimator steps of each trained pair")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--markdown", action="store_true", help="one table row per pair instead of JSON lines")
    parser.add_argument("--pairs", default="*", help="only the saved pairs whose name matches (e.g. '*hopper*__s0')")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.train:
        rows = train_pairs(*args.train, args.n_demos, args.steps, args.seed)
    else:
        paths = sorted(
            p
            for out in args.out
            for p in (out / "density").glob(f"{args.pairs}.pt")
            if not p.name.endswith(".weights.pt")
        )
        rows = [saved_pair(path) for path in paths]
    print(markdown(rows) if args.markdown else "\n".join(json.dumps(row) for row in rows))


if __name__ == "__main__":
    main()
