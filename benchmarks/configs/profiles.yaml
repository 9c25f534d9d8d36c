# Budgets of benchmarks/run_all.py. Every profile runs the same protocol (docs/index.md, Honesty notes): evaluate every
# `eval_every` policy updates with `eval_episodes` episodes, keep every evaluation; the headline is the final score
# (mean of the last `final_window` evaluations), the max over evaluations is kept as the paper's protocol.
# `updates` counts policy gradient updates: the public code runs 1e6 iterations and updates the policy on every
# 2nd one (5e5 updates), evaluating every 1e3 iterations (= every 500 updates, 1000 evaluations).
# A run is identified by (profile, source, task, algorithm, seed): change a budget under a new profile name,
# not in place, or finished runs in an existing runs.jsonl will not match the new settings.
# `selection_episodes` (default 0) adds checkpoint selection by the state distance to D* on episodes of its own; it
# changes no evaluation, so it is outside the settings hash and a run's record says whether it had it.

defaults:  # shared by every profile (the paper's hyper-parameter table); a profile may override any of them
  batch_size: 64
  learning_rate: 1.0e-4
  density_estimator: vqvae
  density_learning_rate: 1.0e-3
  density_batch_size: 64
  density_kwargs: {}
  n_importance_samples: 1
  final_window: 5
  log_interval: 1000

profiles:
  smoke:
    description: Tiny budget for the tests and a first look at a new task list; numbers mean nothing.
    source: synthetic
    tasks: [smoke]
    algorithms: [adr_upper_bound, adr_density_ratio, bc_all, bc_demos]
    seeds: [0]
    density_steps: 20
    density_kwargs: {hidden_dim: 64}  # smaller estimators so that the tests stay fast; not the paper's 750
    updates: 200
    eval_every: 50
    eval_episodes: 2
    final_window: 2
    log_interval: 100

  quick:
    description: >-
      The README default: the embedded Hopper datasets (made on first use, no download), seed 0, ADR against BC;
      minutes on 2 cores. A demonstration that everything runs, far below the paper's budget: not a result.
    source: embedded
    tasks: [embedded]
    algorithms: [adr_upper_bound, adr_density_ratio, bc_all, bc_demos]
    seeds: [0]
    density_steps: 1000
    updates: 5000
    eval_every: 1000
    eval_episodes: 5
    final_window: 3  # 5 evaluations in all: the final score is the mean of the last 3

  standard:
    description: >-
      Every imitation algorithm and the IQL oracle, 4 seeds, on the local Gym-MuJoCo datasets (hopper,
      halfcheetah, walker2d, ant), at 1/20 of the paper's density steps and 1/25 of its policy updates. Cost,
      from the records of results/standard (runs.jsonl and density/*.json, 2026-12-14; wall times on the 2-core
      machine with three jobs sharing it): per (task, seed) the two estimator pairs and W take a median 16 min
      and the 7 imitation runs 13 min (max ADE 6 of them), 20-100 min together (median 30; the 2M-transition
      medium-expert tasks cost most), and the IQL oracle a median 10 min more (7-47 over its 34 runs to
      2026-12-16; d3rlpy, skipped without `make oracle-venv`). The 48 (task, seed) pairs are about 32 h of one
      such job (48 x ~40 min): run it in the background with --stack-seeds and --jobs 2 (one run_all.py per
      --out); it resumes where it stopped. That is more than the few hours this
      profile was meant to fit on 2 cores: a task fits them (1-2.5 h for its 32 runs), the 12 tasks do not; the
      budget was kept so that the runs already recorded stay comparable. door-human and door-cloned (LfD(1), D*
      = the best episode of D^ itself, as the paper; local data made by `sb3-adr datasets adroit` from the DAPG
      release) were added on 2026-12-18 and ran on 2026-12-25 (door-cloned's data: `sb3-adr datasets adroit --from
      ../shared/adroit_dapg --tasks door --only cloned`, 8.4 min); the IQL oracle runs on them (its
      environment has no gymnasium-robotics: it exports its policy at every evaluation point and the project's
      process evaluates it). The paper's other Adroit rows (hammer, pen and relocate, human and cloned) and its
      Kitchen rows are not in this profile: their data come only through Minari's download (the DAPG release
      holds door's human demonstrations only; Kitchen's are a Git LFS object that these machines cannot
      reach); the `paper` profile lists them, for `--source minari` where a network is.
    source: local
    tasks: [gym_mujoco, door-human, door-cloned]
    algorithms: [adr_upper_bound, adr_weighted, adr_density_ratio, adr_no_ade, adr_no_dwr, adr_max_ade, bc_all, bc_demos,
                 iql_oracle]
    seeds: [0, 2, 4, 6]
    density_steps: 5000
    updates: 20000
    eval_every: 2000
    eval_episodes: 10

  budget:
    description: >-
      The budget question of the "beyond the paper" issue: do BC on D*, BC on D and the two ADR objectives rank
      the same at the paper's 5e5 policy updates as at the standard profile's 2e4? BC on D* passes over its
      5,000 transitions ~256 times in 2e4 updates of batch 64; a method on D (0.2M-2M transitions) sees each
      sample fewer than 7 times. Estimators as in `standard` (5,000 steps); an evaluation every 25,000 updates
      (the learning curve; its first point is past the standard budget), 10 episodes each; the final score is
      the mean of the last 3 (updates 450k-500k).
    source: local
    tasks: [hopper-medium-replay, halfcheetah-medium, ant-medium]
    algorithms: [bc_all, bc_demos, adr_upper_bound, adr_density_ratio]
    seeds: [0, 2, 4, 6]
    density_steps: 5000
    updates: 500000
    eval_every: 25000
    eval_episodes: 10
    final_window: 3

  beyond:
    description: >-
      The "beyond the paper" benchmark (docs/algorithm.md, Beyond the paper): the anchored objective at five
      temperatures (0.5, 1, 2, 4, 8; selected per task by the rollout-state distance to D*, never by a return;
      4 and 8 added after hopper-medium-replay's weights; at 4 and 8 also with D*'s own observation statistics,
      added after its LfD(1) runs; algorithms.yaml says why), ISW-BC, DWBC, the
      best ADR objective of `standard` (density_ratio, by IQM), BC on D* with D's and with D*'s own statistics
      and BC on D, with 5 demonstrations and with 1 (the best episode), 4 seeds. Budget from the `budget`
      profile: on hopper-medium-replay the curves of BC on D and of ADR at 5e5 updates are flat from their first
      evaluation (25k updates) on, and BC on D* gains nothing from more updates (its final score at 5e5, 79.4,
      is below its 2e4 one, 101.0), so 1e5 updates (5x `standard`), an evaluation every 10k (the curve that shows it
      flattened), the final score the mean of the last 3 (80k-100k). Estimators as in `standard`. Runs begun
      from 2026-12-24 19:09 UTC on (halfcheetah-medium's with one demonstration and its last three groups with
      5, and the five tasks after it) also keep the policy nearest D* at their evaluations, measured on 5 selection episodes of their own, and
      score it at the end (checkpoint selection, a held-out test of it: docs/beyond-the-paper.md); final scores
      are unchanged by it.
    source: local
    tasks: [gym_mujoco]
    n_demos: [5, 1]
    algorithms: [bc_all, bc_demos, bc_demos_own, anchored_t05, anchored_t1, anchored_t2, anchored_t4, anchored_t8,
                 anchored_own_t4, anchored_own_t8, iswbc, dwbc, adr_density_ratio]
    seeds: [0, 2, 4, 6]
    density_steps: 5000
    updates: 100000
    eval_every: 10000
    eval_episodes: 10
    final_window: 3
    selection_episodes: 5  # checkpoint selection; not in the settings hash (it changes nothing trained)

  robustness:
    description: >-
      The paper's robustness study (its robustness paragraph and figure): Gaussian noise on the demonstrations'
      actions, a + w N(0, 1) clipped to the action bounds and drawn once per seed (ADR's
      demonstrations_action_noise), w in {0, 0.1, 0.3, 0.6, 0.9}, on the four -medium tasks; ADR as the paper
      runs it (Eq. 11) and BC on D*, at the standard budget, 4 seeds. Rows `task__w<w>` in the report, and a
      figure of the final score against w. The `beyond` benchmark's method, `anchored_selected`, joins with its
      candidates (BC on D* with D*'s own statistics and the seven anchored settings), selected per row by the
      state distance to D*'s states (which the noise does not touch), as a user with noisy demonstrations would
      select; at this budget, not the beyond profile's. Not run yet.
    source: local
    tasks: [hopper-medium, halfcheetah-medium, walker2d-medium, ant-medium]
    demonstrations_action_noise: [0.0, 0.1, 0.3, 0.6, 0.9]
    algorithms: [adr_upper_bound, bc_demos, bc_demos_own, anchored_t05, anchored_t1, anchored_t2, anchored_t4,
                 anchored_t8, anchored_own_t4, anchored_own_t8]
    seeds: [0, 2, 4, 6]
    density_steps: 5000
    updates: 20000
    eval_every: 2000
    eval_episodes: 10

  ood:
    description: >-
      The paper's OOD comparison (its "Comparison of different methods' OOD risk" and appendix): the actions of
      ADR (Eq. 11), BC on D* and the IQL oracle on the last 20 states of D*'s best episode against the expert's,
      as heatmaps (every run saves them; the report draws them), on hopper-medium and walker2d-medium, seed 0, at
      the standard budget. CQL is left out: 72 min per run here (cql_oracle, algorithms.yaml). The IQL oracle
      needs `make oracle-venv`. hopper-medium ran on 2026-12-24, walker2d-medium on 2026-12-25 on the standard
      profile's walker2d -v1 data, remade with OPENBLAS_CORETYPE=SkylakeX (docs/reproduction.md, The OOD
      comparison; docs/datasets.md, Remaking on another machine).
    source: local
    tasks: [hopper-medium, walker2d-medium]
    algorithms: [adr_upper_bound, bc_demos, iql_oracle]
    seeds: [0]
    density_steps: 5000
    updates: 20000
    eval_every: 2000
    eval_episodes: 10

  paper:
    description: >-
      The paper's budget: 1e5 steps per estimator, 5e5 policy updates, batch 64, 10 episodes every 500 updates
      (every 1e3 iterations of the public code: 1000 evaluations, all kept), seeds {0, 2, 4, 6}, every task.
    source: local
    tasks: [gym_mujoco, adroit, kitchen]
    algorithms: [adr_upper_bound, adr_weighted, adr_density_ratio, adr_no_ade, adr_no_dwr, adr_max_ade, bc_all, bc_demos,
                 iql_oracle]
    seeds: [0, 2, 4, 6]
    density_steps: 100000
    updates: 500000
    eval_every: 500
    eval_episodes: 10

  oracle_cost:
    description: >-
      A timing, not a result: 1000 updates of each oracle on walker2d-medium-expert (local -v2 datasets), one
      seed, to measure what an update costs (`(wall_s - eval_wall_s) / updates` in runs.jsonl; run both at once
      with --jobs 2 so that they share the machine alike). docs/getting-started.md, Oracle baselines.
    source: local
    tasks: [walker2d-medium-expert]
    algorithms: [iql_oracle, cql_oracle]
    seeds: [0]
    density_steps: 1000  # unused: the oracles train no density estimator
    updates: 1000
    eval_every: 500
    eval_episodes: 2
    final_window: 2
