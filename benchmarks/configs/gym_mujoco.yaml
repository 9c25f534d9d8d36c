# Gym-MuJoCo, LfD(5): D^ = medium / medium-replay / medium-expert, D* = the 5 best episodes of the expert dataset.
# Sources: `local` = datasets made by `sb3-adr datasets make ENV_ID --from BEHAVIOR_DIR` (the D4RL recipe on the
# v5 envs, docs/datasets.md); `minari` = the official Minari remote, which has only medium and expert (and
# simple): the medium-replay and medium-expert tasks are unavailable there.
# paper_objective: the objective behind the paper's published ADR number (its hyper-parameter table: Eq. 11,
# upper_bound, on every task except halfcheetah-medium-replay, which uses Eq. 9, weighted).
suite: gym_mujoco
defaults:
  domain: gym_mujoco
  n_demos: 5
  paper_objective: upper_bound
hints:
  local: "make it with `sb3-adr datasets make {env_id} --from BEHAVIOR_DIR{version_option}`, BEHAVIOR_DIR a run of `sb3-adr behavior train {env_id} --out BEHAVIOR_DIR` or a folder of its exported actors (benchmarks/behavior/; docs/datasets.md)"
  minari: "download it with `minari download {dataset_id}` (needs network and minari[hf])"
# walker2d and ant read -v1: their -v0 datasets (and the behaviour runs they came from) were lost with the machine
# that made them on 2026-12-16; the -v1 ones are made from new behaviour runs (docs/datasets.md). Records on -v0
# stay in runs.jsonl; run_all.py runs those tasks again on -v1 and report.py never mixes the two.
# walker2d-medium-expert reads -v2 (the same behaviour run, rolled out with --portable; 2026-12-17).
tasks:
  hopper-medium:
    env_id: Hopper-v5
    local: {dataset: local/hopper/medium-v0, demonstrations: local/hopper/expert-v0}
    minari: {dataset: mujoco/hopper/medium-v0, demonstrations: mujoco/hopper/expert-v0}
  hopper-medium-replay:
    env_id: Hopper-v5
    local: {dataset: local/hopper/medium-replay-v0, demonstrations: local/hopper/expert-v0}
    minari: {unavailable: no mujoco/hopper/medium-replay dataset on the official Minari remote}
  hopper-medium-expert:
    env_id: Hopper-v5
    local: {dataset: local/hopper/medium-expert-v0, demonstrations: local/hopper/expert-v0}
    minari: {unavailable: no mujoco/hopper/medium-expert dataset on the official Minari remote}
  halfcheetah-medium:
    env_id: HalfCheetah-v5
    local: {dataset: local/halfcheetah/medium-v0, demonstrations: local/halfcheetah/expert-v0}
    minari: {dataset: mujoco/halfcheetah/medium-v0, demonstrations: mujoco/halfcheetah/expert-v0}
  halfcheetah-medium-replay:
    env_id: HalfCheetah-v5
    paper_objective: weighted  # the only task where the paper optimises Eq. 9
    local: {dataset: local/halfcheetah/medium-replay-v0, demonstrations: local/halfcheetah/expert-v0}
    minari: {unavailable: no mujoco/halfcheetah/medium-replay dataset on the official Minari remote}
  halfcheetah-medium-expert:
    env_id: HalfCheetah-v5
    local: {dataset: local/halfcheetah/medium-expert-v0, demonstrations: local/halfcheetah/expert-v0}
    minari: {unavailable: no mujoco/halfcheetah/medium-expert dataset on the official Minari remote}
  walker2d-medium:
    env_id: Walker2d-v5
    local: {dataset: local/walker2d/medium-v1, demonstrations: local/walker2d/expert-v1}
    minari: {dataset: mujoco/walker2d/medium-v0, demonstrations: mujoco/walker2d/expert-v0}
  walker2d-medium-replay:
    env_id: Walker2d-v5
    local: {dataset: local/walker2d/medium-replay-v1, demonstrations: local/walker2d/expert-v1}
    minari: {unavailable: no mujoco/walker2d/medium-replay dataset on the official Minari remote}
  walker2d-medium-expert:
    env_id: Walker2d-v5
    # -v2, made with --portable: the -v1 data of its first 16 runs could not be remade on another CPU
    # (docs/datasets.md, "Remaking on another machine"); those runs stay in runs.jsonl, superseded.
    local:
      dataset: local/walker2d/medium-expert-v2
      demonstrations: local/walker2d/expert-v2
      hint: "make it with `sb3-adr datasets make Walker2d-v5 --from benchmarks/behavior/Walker2d-v5-v1 --version 2 --portable --only medium,expert,medium-expert`"
    minari: {unavailable: no mujoco/walker2d/medium-expert dataset on the official Minari remote}
  ant-medium:
    env_id: Ant-v5
    local: {dataset: local/ant/medium-v1, demonstrations: local/ant/expert-v1}
    minari: {dataset: mujoco/ant/medium-v0, demonstrations: mujoco/ant/expert-v0}
  ant-medium-replay:
    env_id: Ant-v5
    local: {dataset: local/ant/medium-replay-v1, demonstrations: local/ant/expert-v1}
    minari: {unavailable: no mujoco/ant/medium-replay dataset on the official Minari remote}
  ant-medium-expert:
    env_id: Ant-v5
    local: {dataset: local/ant/medium-expert-v1, demonstrations: local/ant/expert-v1}
    minari: {unavailable: no mujoco/ant/medium-expert dataset on the official Minari remote}
