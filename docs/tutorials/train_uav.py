"""Train a UAV policy with stable-baselines3 PPO (a tiny budget), then fly it."""

import json
from pathlib import Path

import numpy as np

from baselines.learned import LearnedPolicy
from recon_env import ReconConfig
from recon_env.eval import metrics
from recon_env.eval.rollout import run_policies
from training import train as train_mod
from training.sb3_config import TrainConfig

tc = TrainConfig(
    group="uav",
    algo="ppo",
    total_timesteps=4096,  # the shipped policy used 4 million
    n_envs=2,  # 2 environments x 4 UAVs = 8 slots of one VecEnv
    seed=0,
    observation="uav_body",  # body-frame features (baselines.learned.uav_body_features)
    env_overrides={"episode_steps": 200},
    n_steps=256,
    batch_size=256,
    n_epochs=2,
    net_arch=(32, 32),
    eval_freq=2048,
    eval_seeds=(1000,),
    eval_steps=200,
    checkpoint_freq=0,
    tensorboard=False,
    progress_bar=False,
)
out = Path("run")
info = train_mod.train(tc, out)
print("trained for", info["timesteps"], "timesteps")
print("run folder:", sorted(p.name for p in out.iterdir()))
for line in (out / "evaluations.jsonl").read_text().splitlines():
    row = json.loads(line)
    print(
        f"t={row['timesteps']:5d} {row['controller']:8s} seed {row['seed']}: "
        f"mean radius error {row['uav_radius_error_mean']:.2f} m"
    )

# The saved policy acts from the default observation, like the analytic controller.
policy = LearnedPolicy.load(out)
cfg = ReconConfig.paper(episode_steps=200)
(rollout,), _ = run_policies(cfg, seeds=[1000], policies={"uav": policy})
print("learned, seed 1000:", round(metrics.summarize(rollout)["uav_radius_error_mean"], 2), "m")
obs = np.zeros((4, 24), np.float32)  # four default UAV observations (M = 4)
print("actions for 4 zero observations [rad/s]:", policy.predict(obs)[0].ravel())
