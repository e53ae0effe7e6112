# recon/uav_any: the UAVs learn to orbit on the size-invariant "set" observation (own features,
# the K nearest sensed UAVs, a mask; recon_env/task/set_observations.py), UGVs on autopilot.
# Each group also gives its "neighbours" [n, K, F], the set input of BenchMARL's Deepsets.
learners: [uav]
episode_steps: 1000
observation: set
reward: default
reward_weights: {}
terminate_on_collision: false
overrides: {}
