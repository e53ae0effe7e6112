# recon/ugv_flock: the UGVs learn velocity consensus and spacing (UAVs on autopilot).
# The UAVs fly their reference controller. Fields: recon_env.envs.benchmarl.ReconTaskConfig.
learners: [ugv]
episode_steps: 1000
observation: default
reward: default
reward_weights: {}
terminate_on_collision: false
overrides: {}
