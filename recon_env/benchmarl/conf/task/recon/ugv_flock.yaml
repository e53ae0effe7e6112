# recon/ugv_flock: the UGVs learn velocity consensus and spacing; the UAVs fly on their
# reference controller (autopilot). Fields: recon_env.benchmarl.ReconTaskConfig.
learners: [ugv]
episode_steps: 1000
observation: default
reward: default
reward_weights: {}
terminate_on_collision: false
overrides: {}
