"""Custom observation and reward hooks on the PettingZoo environment."""

import numpy as np
from gymnasium import spaces

import recon_env
from baselines import UAVReferencePolicy
from recon_env.task import hooks


class RadiusObservation:
    """UAVs observe only their radius error and the bearing of the centroid estimate."""

    def spaces(self, config):
        ugv = hooks.OnBoardObservation().spaces(config)["ugv"]  # UGVs keep the default
        return {"ugv": ugv, "uav": spaces.Box(-np.inf, np.inf, (3,), np.float32)}

    def __call__(self, world):
        delta = world.uav_pos - world.uav_chat[:, None, :]  # p - c_hat (B, M, 2)
        radius = np.linalg.norm(delta, axis=-1)
        err = radius - np.asarray(world.config.d)[None, :]
        bearing = np.arctan2(delta[..., 1], delta[..., 0]) - world.uav_heading
        uav = np.stack([err, np.cos(bearing), np.sin(bearing)], axis=-1)
        return {"ugv": world.ugv_obs, "uav": uav}


def orbit_and_spacing(world):
    """UAVs: minus the absolute radius error, minus 1 while closer than 0.1 m to another."""
    err = np.abs(world.uav_radius_error())
    close = world.uav_separation() < 0.1
    return {"uav": -err - close.astype(float)}


hooks.register_reward("orbit_and_spacing", lambda: orbit_and_spacing)

env = recon_env.parallel_env(
    learners=("uav",),
    observation_fn=RadiusObservation(),
    reward_fn="orbit_and_spacing",  # a registered name, or the function itself
    episode_steps=400,
)
obs, infos = env.reset(seed=0)
print("observation space of uav_0:", env.observation_space("uav_0"))
print("first observation of uav_0:", np.round(obs["uav_0"], 3))

# The paper's controller needs the default observation: fly it from a second environment
# with the same seed and feed its actions to this one (both start from the same state).
ref_env = recon_env.parallel_env(learners=("uav",), episode_steps=400)
ref_obs, _ = ref_env.reset(seed=0)
policy = UAVReferencePolicy.from_env(ref_env)
returns = dict.fromkeys(env.agents, 0.0)
while env.agents:
    actions = {a: policy.predict(ref_obs[a])[0] for a in env.agents}
    obs, rewards, terms, truncs, infos = env.step(actions)
    ref_obs, *_ = ref_env.step(actions)
    for a, r in rewards.items():
        returns[a] += r
print("returns under the custom reward:", {a: round(r, 2) for a, r in returns.items()})
print("final radius errors [m]:", {a: round(i["radius_error"], 4) for a, i in infos.items()})
