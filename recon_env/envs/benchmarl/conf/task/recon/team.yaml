# recon/team: both groups learn (two BenchMARL agent groups, "ugv" and "uav").
# Fields: recon_env.envs.benchmarl.ReconTaskConfig.
learners: [ugv, uav]
episode_steps: 1000
observation: default
reward: default
reward_weights: {}
terminate_on_collision: false
overrides: {}
