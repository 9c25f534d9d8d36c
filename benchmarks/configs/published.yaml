# The paper's published ADR numbers (mean +- population std, ddof=0, over seeds {0, 2, 4, 6}), from
# /work/shared/paper/adr_paper.tex:
# Table "Experimental results of Gym-Mujoco domain" (LfD(5)) and Table "Experimental results of Kitchen and
# Androits domains" (LfD(1)). Measured on the D4RL v2 datasets and envs, and each seed's value is the MAXIMUM
# normalised score seen during training (Table "Experimental results from All seeds": "the value of each seed is
# obtained by returning the maximum value"). Our data are not D4RL's and our headline is the final score:
# these numbers are context, not a target. The objective behind each is the task's paper_objective.
source: adr_paper.tex
protocol: max over training (up to 1000 evaluations), D4RL v2 data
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
