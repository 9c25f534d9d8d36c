# The paper's published ADR numbers (mean +- population std, ddof=0, over seeds {0, 2, 4, 6}), from
# /work/shared/paper/adr_paper.tex:
# Table "Experimental results of Gym-Mujoco domain" (LfD(5)) and Table "Experimental results of Kitchen and
# Androits domains" (LfD(1)). Measured on D4RL's datasets and envs (the paper names no versions), and each seed's
# value is the MAXIMUM normalised score seen during training (Table "Experimental results from All seeds": "the
# value of each seed is obtained by returning the maximum value"). Our data are not D4RL's and our headline is the
# final score: these numbers are context, not a target. The objective behind each is the task's paper_objective.
source: adr_paper.tex
protocol: max over training (up to 1000 evaluations), D4RL data
adr:
  hopper-medium-expert: [109.1, 3.2]
  halfcheetah-medium-expert: [74.3, 2.1]
  walker2d-medium-expert: [110.1, 0.2]
  ant-medium-expert: [132.7, 0.3]
  hopper-medium: [69.0, 1.1]
  halfcheetah-medium: [44.0, 0.1]
  walker2d-medium: [86.3, 1.7]
  ant-medium: [106.6, 0.5]
  hopper-medium-replay: [74.7, 1.7]
  halfcheetah-medium-replay: [39.2, 0.1]
  walker2d-medium-replay: [67.3, 4.7]
  ant-medium-replay: [95.4, 1.1]
  door-cloned: [4.8, 1.1]
  door-human: [12.6, 3.9]
  hammer-cloned: [17.6, 3.3]
  hammer-human: [21.7, 11.8]
  pen-cloned: [84.4, 19.2]
  pen-human: [120.6, 10.3]
  relocate-cloned: [-0.2, 0.0]
  relocate-human: [2.0, 1.4]
  kitchen-mixed: [87.5, 1.8]
  kitchen-partial: [80.6, 2.7]
  kitchen-complete: [95.0, 0.0]  # the paper's "kitchen-completed"; one seed only in its all-seeds table
# The mean of the last 10 evaluations in the training logs the authors released (Adroit / Kitchen, 4 seeds),
# (read from those logs by the project's design notes): the paper's own runs, scored the way our headline is.
adr_final_from_logs:
  door-human: 1.7
  hammer-human: 1.8
  pen-human: 71.9
  pen-cloned: 44.3
  kitchen-mixed: 63.2
  kitchen-partial: 61.8
# The other columns of those two tables, as the paper prints them (means without std, D4RL data), in its column
# order; null where it prints "-". report.py puts them beside its ADR and ours, per task. The paper's own totals
# check this transcription (tests/test_report.py); they agree but for its Kitchen total of BC, printed 104.5
# where its three rows sum to 154.5 (its Kitchen & Adroit total, 259, uses 154.5).
other_methods:
  gym_mujoco:
    caption: >-
      the paper's Table "Experimental results of Gym-Mujoco domain" (LfD(5)); its appendix says that "the
      majority" of these are cited from CEIL (Liu et al. 2023), without saying which, or by which protocol
    columns: [ORIL (TD3+BC), SQIL (TD3+BC), IQ-Learn, ValueDICE, DemoDICE, SMODICE, CEIL]
    rows:
      hopper-medium-expert: [51.2, 5.9, 21.7, 72.6, 63.7, 64.7, 80.8]
      halfcheetah-medium-expert: [79.6, 11.8, 6.2, 1.2, 59.5, 63.8, 33.9]
      walker2d-medium-expert: [38.3, 13.6, 5.2, 7.4, 101.6, 55.4, 99.4]
      ant-medium-expert: [6.0, -5.7, 18.7, 30.2, 112.4, 112.4, 85.0]
      hopper-medium: [42.1, 45.2, 17.2, 59.8, 50.2, 54.1, 94.5]
      halfcheetah-medium: [45.1, 14.5, 6.4, 2.0, 41.9, 42.6, 45.1]
      walker2d-medium: [44.1, 12.2, 13.1, 2.8, 66.3, 62.2, 103.1]
      ant-medium: [25.6, 20.6, 22.8, 27.3, 82.8, 86.0, 99.8]
      hopper-medium-replay: [26.7, 27.4, 15.4, 80.1, 26.5, 34.9, 45.1]
      halfcheetah-medium-replay: [2.7, 15.7, 4.8, 0.9, 38.7, 38.4, 43.3]
      walker2d-medium-replay: [22.9, 7.2, 10.6, 0.0, 38.8, 40.6, 81.1]
      ant-medium-replay: [24.5, 23.6, 27.2, 32.7, 68.8, 69.7, 101.4]
  adroit_kitchen:
    caption: >-
      the paper's Table "Experimental results of Kitchen and Androits domains" (LfD(1)); by its caption and
      appendix: BC and IQL with the true rewards (oracle) quoted from Kostrikov et al. 2021 (the IQL paper), CQL
      (oracle) from that paper too (caption) or from Kumar et al. 2020 (appendix), IQL (OTR) on Adroit from Luo et
      al. 2023 and on Kitchen from the authors' run of OTR's official code, IQL (CLUE) from Liu et al. 2023
    columns: [BC, CQL (oracle), IQL (oracle), IQL (OTR), IQL (CLUE)]
    rows:
      door-cloned: [0.0, 0.4, 1.6, 0.01, 0.02]
      door-human: [2.0, 9.9, 4.3, 5.92, 7.7]
      hammer-cloned: [0.6, 2.1, 2.1, 0.88, 1.4]
      hammer-human: [1.2, 4.4, 1.4, 1.79, 1.9]
      pen-cloned: [37.0, 39.2, 37.3, 46.87, 59.4]
      pen-human: [63.9, 37.5, 71.5, 66.82, 82.9]
      relocate-cloned: [-0.3, -0.1, -0.2, -0.24, -0.23]
      relocate-human: [0.1, 0.2, 0.1, 0.11, 0.2]
      kitchen-mixed: [51.5, 51.0, 51.0, 50.0, null]
      kitchen-partial: [38.0, 49.8, 46.3, 50.0, null]
      kitchen-complete: [65.0, 43.8, 62.5, 50.0, null]  # the paper's "kitchen-completed"
