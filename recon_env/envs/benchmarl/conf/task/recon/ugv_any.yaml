# recon/ugv_any: the UGVs learn to flock on the size-invariant "set" observation (own features,
# the K nearest graph neighbours, a mask; recon_env/task/set_observations.py), UAVs on autopilot.
# Each group also gives its "neighbours" [n, K, F], the set input of BenchMARL's Deepsets.
learners: [ugv]
episode_steps: 1000
observation: set
reward: default
reward_weights: {}
terminate_on_collision: false
overrides: {}
