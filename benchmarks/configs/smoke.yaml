# The smoke profile's tasks: small synthetic Adroit / Kitchen datasets from scripted and noisy controllers, made on
# first use by sb3_adr.datasets.synthetic.make_synthetic_datasets (or `sb3-adr datasets synthetic ENV_ID`):
# D^ = the noisy controller's episodes, D* = the best episode of the scripted controller.
# They exercise the Adroit (success rate) and Kitchen (task count) code paths; they are NOT the human / cloned
# D4RL data, so their task names carry "-synthetic" and no published number is put beside them.
suite: smoke
maker: synthetic
defaults:
  n_demos: 1
  paper_objective: upper_bound
hints:
  synthetic: "make it with `sb3-adr datasets synthetic {env_id}` (run_all.py does it for you when the maker is installed)"
tasks:
  door-synthetic:
    env_id: AdroitHandDoor-v1
    domain: adroit
    success_rate: true
    synthetic: {dataset: synthetic/door/noisy-v0, demonstrations: synthetic/door/scripted-v0}
  kitchen-synthetic:
    env_id: FrankaKitchen-v1
    domain: kitchen
    reference: [0.0, 4.0]
    synthetic: {dataset: synthetic/kitchen/noisy-v0, demonstrations: synthetic/kitchen/scripted-v0}
