# The algorithms of run_all.py: every imitation one goes through the same data (D^ u D*, states normalised with
# D's statistics) and the same deterministic MLP policy; only the objective (and for bc_demos the data) differs.
# role: adr (the method, compared against every other imitation algorithm by probability of improvement),
# baseline, ablation, candidate (a setting among which the reward-free selection picks; reported as the selected
# method and one by one), oracle (offline RL with the true rewards, at the end of this file: context only).
# Density estimators are trained once per (task, seed, ade_weight) and shared by every algorithm that needs them.

adr_upper_bound:
  label: ADR, upper bound (Eq. 11)
  role: adr
  objective: upper_bound
adr_weighted:
  label: ADR, weighted (Eq. 9)
  role: adr
  objective: weighted
adr_density_ratio:
  label: ADR, sign-consistent density ratio
  role: adr
  objective: density_ratio
adr_no_ade:
  label: ADR without ADE (lambda = 0)
  role: ablation
  objective: upper_bound
  ade_weight: 0.0
adr_no_dwr:
  # Unweighted regression on D is exactly BC on D: it is run once, as bc_all, and report.py labels it twice.
  label: ADR without DWR (= BC on D)
  role: ablation
  same_as: bc_all
adr_max_ade:
  label: max ADE (maximise log P*(pi(s)|s))
  role: ablation
  objective: max_expert_density
bc_all:
  label: BC on D (D^ u D*)
  role: baseline
  objective: unweighted
bc_demos:
  label: BC on D* only
  role: baseline
  objective: unweighted
  policy_data: demonstrations

# Beyond the paper (docs/algorithm.md, "Beyond the paper"): BC on D* with D*'s own normalisation statistics, the
# anchored objective at five temperatures and, below, at two with D*'s own statistics (the candidates of the reward-free selection, with BC on D*), and the
# two same-family baselines. `model_kwargs` are extra ADR constructor arguments (in the settings hash only when
# present, so the hashes of the algorithms above do not change).
bc_demos_own:
  label: BC on D* only, D*'s own statistics
  role: baseline
  objective: unweighted
  policy_data: demonstrations
  model_kwargs: {observation_statistics: demonstrations}
anchored_t05:
  label: anchored (tau 0.5)
  role: candidate
  objective: anchored
  model_kwargs: {weight_temperature: 0.5, auxiliary_weight: 1.0}
anchored_t1:
  label: anchored (tau 1)
  role: candidate
  objective: anchored
  model_kwargs: {weight_temperature: 1.0, auxiliary_weight: 1.0}
anchored_t2:
  label: anchored (tau 2)
  role: candidate
  objective: anchored
  model_kwargs: {weight_temperature: 2.0, auxiliary_weight: 1.0}
# tau 4 and 8 added on 2026-12-18 after hopper-medium-replay's first anchored runs: there W on D* is -1.0 +- 1.3
# and on D^ 13.3 +- 8.5 (std over D 8.7), so tau 0.5 / 1 / 2 leave D^ a mean weight of 0.50 / 0.30 / 0.15
# (D*'s share of the loss 0.67 for tau 0.5), far from "near zero where D^ cannot help"; the selection among all
# five stays reward-free (state distances).
anchored_t4:
  label: anchored (tau 4)
  role: candidate
  objective: anchored
  model_kwargs: {weight_temperature: 4.0, auxiliary_weight: 1.0}
anchored_t8:
  label: anchored (tau 8)
  role: candidate
  objective: anchored
  model_kwargs: {weight_temperature: 8.0, auxiliary_weight: 1.0}
# The anchored objective normalises the policy's observations with D's statistics, so as tau grows it tends to
# bc_demos (D's statistics), not to the stronger BC on D* the report compares it with when that is bc_demos_own.
# Added on 2026-12-23 after hopper-medium-replay's LfD(1) runs, where the two BCs differ most (50.5 and 77.2):
# the same objective with D*'s own statistics, at the two temperatures whose weights were near zero on D^ there
# (D*'s share of the loss 0.93-0.98 in both settings; 0.67-0.92 at tau <= 2), so that the anchor can be either BC. The selection
# stays reward-free, over every candidate.
anchored_own_t4:
  label: anchored (tau 4, D*'s own statistics)
  role: candidate
  objective: anchored
  model_kwargs: {weight_temperature: 4.0, auxiliary_weight: 1.0, observation_statistics: demonstrations}
anchored_own_t8:
  label: anchored (tau 8, D*'s own statistics)
  role: candidate
  objective: anchored
  model_kwargs: {weight_temperature: 8.0, auxiliary_weight: 1.0, observation_statistics: demonstrations}
iswbc:
  label: ISW-BC (Li et al. 2023)
  role: baseline
  objective: iswbc
dwbc:
  label: DWBC (Xu et al. 2022)
  role: baseline
  objective: dwbc

# Oracle offline RL with the TRUE REWARDS, which ADR never sees (the paper's "IQL (oracle)" / "CQL (oracle)"):
# context for the report, not what ADR is compared against. Trained on D = D^ u D* as the paper did (its
# appendix, OOD analysis), through d3rlpy 2.8 in its own virtual environment (`make oracle-venv`: d3rlpy pins
# gymnasium 1.0.0); run_all.py skips them, saying so, when that environment is missing. Hyper-parameters are
# d3rlpy's reproduction settings for D4RL locomotion (not tuned here); the budget (updates, evaluations) is the
# profile's, like every other algorithm's. Gym-MuJoCo and Adroit tasks (not Kitchen, whose observations are
# dicts): the oracle environment has no gymnasium-robotics, so on Adroit it exports its policy at every evaluation
# point and the project's process evaluates it, success rate included (benchmarks/_bench_oracle.py). IQL's
# settings are the same on Adroit (the IQL paper used temperature 0.5 and policy dropout 0.1 there: not applied).
iql_oracle:
  label: IQL (oracle, true rewards; d3rlpy)
  role: oracle
  engine: d3rlpy
  domains: [gym_mujoco, adroit]
  engine_kwargs:
    algorithm: iql
    actor_learning_rate: 3.0e-4
    critic_learning_rate: 3.0e-4
    batch_size: 256
    expectile: 0.7
    weight_temp: 3.0
    max_weight: 100.0
    return_based_reward_multiplier: 1000.0  # rewards scaled by 1000 / (max - min episode return), as d3rlpy does
    cosine_actor_lr: true                    # actor learning rate cosine-annealed over the profile's updates
cql_oracle:
  # In no profile: 0.215 s per update against IQL's 0.044 s in the same `oracle_cost` run (2026-12-18, 2-core
  # Intel Xeon; results/oracle_cost/runs.jsonl), about 72 min per run at the standard budget, 58 h for its 48
  # runs. Select it with --algorithms cql_oracle where the time (or a GPU) is there.
  label: CQL (oracle, true rewards; d3rlpy)
  role: oracle
  engine: d3rlpy
  domains: [gym_mujoco]
  engine_kwargs:
    algorithm: cql
    actor_learning_rate: 1.0e-4
    critic_learning_rate: 3.0e-4
    temp_learning_rate: 1.0e-4
    alpha_learning_rate: 0.0
    conservative_weight: 5.0  # d3rlpy's default; its D4RL script takes 10.0 on the *-medium-v0 sets: no per-task tuning
    n_action_samples: 10
    batch_size: 256
    hidden_units: [256, 256, 256]
