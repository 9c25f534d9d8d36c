# The quick profile's tasks: small Hopper-v5 datasets rolled out from the actor weights shipped with the package
# (sb3_adr/datasets/weights), made on first use by sb3_adr.datasets.embedded.make_embedded_datasets (or
# `sb3-adr datasets embedded`). The D4RL recipe on a small scale: NOT the D4RL data behind the paper's numbers.
suite: embedded
maker: embedded
defaults:
  domain: gym_mujoco
  n_demos: 5
  paper_objective: upper_bound
hints:
  embedded: "make it with `sb3-adr datasets embedded` (run_all.py does it for you when the maker is installed)"
tasks:
  hopper-medium:
    env_id: Hopper-v5
    embedded: {dataset: embedded/hopper/medium-v0, demonstrations: embedded/hopper/expert-v0}
  hopper-medium-expert:
    env_id: Hopper-v5
    embedded: {dataset: embedded/hopper/medium-expert-v0, demonstrations: embedded/hopper/expert-v0}
