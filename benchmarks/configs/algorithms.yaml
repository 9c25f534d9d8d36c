# The algorithms of run_all.py: every one goes through the same data (D^ u D*, states normalised with D's
# statistics) and the same deterministic MLP policy; only the objective (and for bc_demos the data) differs.
# role: adr (the method, compared against every other algorithm by probability of improvement), baseline, ablation.
# Density estimators are trained once per (task, seed, ade_weight) and shared by every algorithm that needs them.

adr_upper_bound:
  label: ADR, upper bound (Eq. 11)
  role: adr
  objective: upper_bound
adr_weighted:
  label: ADR, weighted (Eq. 9)
  role: ablation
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

# Oracle offline RL with the true rewards (IQL / CQL, e.g. through d3rlpy) is not run: d3rlpy 2.8 pins
# gymnasium 1.0.0, which this project's environment cannot share (DESIGN.md section 6).
