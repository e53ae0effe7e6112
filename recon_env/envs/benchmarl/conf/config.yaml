# BenchMARL's experiment configuration (benchmarl/conf/config.yaml) with the recon tasks of
# this package on Hydra's search path: python -m recon_env.envs.benchmarl algorithm=mappo task=recon/uav_orbit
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

# Where these defaults differ from BenchMARL's base_experiment (each is an override away:
# experiment.loggers=[csv,wandb] experiment.max_n_frames=3_000_000 experiment.render=true).
# recon_env.envs.benchmarl.experiment_config() applies the same block from Python.
experiment:
  loggers: [csv]  # BenchMARL's [csv, wandb] needs wandb, which the marl extra does not install
  max_n_frames: 60_000  # a short first run (BenchMARL's default: 3_000_000)
  evaluation_interval: 30_000  # evaluations at 0, 30k and 60k frames (BenchMARL's: 120_000)
  render: false  # true: a video of the first evaluation episode, one 240 px frame per step
