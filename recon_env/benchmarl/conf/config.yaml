# BenchMARL's experiment configuration (benchmarl/conf/config.yaml) with the recon tasks of
# this package on Hydra's search path: python -m recon_env.benchmarl algorithm=mappo task=recon/uav_orbit
defaults:
  - experiment: base_experiment
  - algorithm: ???
  - task: ???
  - model: layers/mlp
  - model@critic_model: layers/mlp
  - _self_

hydra:
  searchpath:
    - pkg://benchmarl/conf

seed: 0
