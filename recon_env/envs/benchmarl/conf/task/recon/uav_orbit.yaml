# recon/uav_orbit: the UAVs learn to orbit the UGVs' centroid (UGVs on autopilot).
# The UGVs fly their reference controller. Fields: recon_env.envs.benchmarl.ReconTaskConfig.
learners: [uav]
episode_steps: 1000
observation: default
reward: default
reward_weights: {}
terminate_on_collision: false
overrides: {}
