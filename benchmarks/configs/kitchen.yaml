# Kitchen, LfD(1): D^ = mixed / partial / complete, D* = its single best episode. The score is the normalised
# task count: 100 * (reward sum) / 4, i.e. reference scores (0, 4); the evaluation env is the one recorded in the
# dataset (its tasks_to_complete). FrankaKitchen-v1 needs mujoco < 3.12 (docs/datasets.md).
suite: kitchen
defaults:
  domain: kitchen
  n_demos: 1
  reference: [0.0, 4.0]
  paper_objective: upper_bound
hints:
  local: "download it once with `minari download {dataset_id}` (needs network), then --source local reuses it"
  minari: "download it with `minari download {dataset_id}` (needs network and minari[hf])"
tasks:
  kitchen-mixed:
    env_id: FrankaKitchen-v1
    local: {dataset: D4RL/kitchen/mixed-v2, demonstrations: D4RL/kitchen/mixed-v2}
    minari: {dataset: D4RL/kitchen/mixed-v2, demonstrations: D4RL/kitchen/mixed-v2}
  kitchen-partial:
    env_id: FrankaKitchen-v1
    local: {dataset: D4RL/kitchen/partial-v2, demonstrations: D4RL/kitchen/partial-v2}
    minari: {dataset: D4RL/kitchen/partial-v2, demonstrations: D4RL/kitchen/partial-v2}
  kitchen-complete:
    env_id: FrankaKitchen-v1
    local: {dataset: D4RL/kitchen/complete-v2, demonstrations: D4RL/kitchen/complete-v2}
    minari: {dataset: D4RL/kitchen/complete-v2, demonstrations: D4RL/kitchen/complete-v2}
