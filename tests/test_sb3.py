"""The SB3 VecEnv over the batched team and the registered Gymnasium single-agent views."""

import pickle
import warnings

import gymnasium
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor, VecNormalize

import recon_env  # noqa: F401  (registers the ids)
from recon_env import ReconConfig, TaskOptions, simulate
from recon_env.envs.gym_envs import ENV_IDS
from recon_env.envs.sb3 import ReconVecEnv, make_vec_env
from recon_env.sim.core import sample_initial_state
from recon_env.task.team import BatchedTeam

SHORT = ReconConfig.paper(episode_steps=8)


def random_actions(venv, rng):
    return rng.uniform(-1, 1, (venv.num_envs, *venv.action_space.shape)).astype(np.float32)


@pytest.mark.parametrize(("group", "n"), [("uav", 4), ("ugv", 7)])
def test_slots_and_spaces(group, n):
    venv = make_vec_env(group, n_envs=3, config=SHORT, seed=0, info_metrics=True)
    assert isinstance(venv, ReconVecEnv)
    assert venv.num_envs == 3 * n
    obs = venv.reset()
    assert obs.shape == (3 * n, *venv.observation_space.shape)
    assert obs.dtype == np.float32
    assert venv.observation_space.contains(obs[0])
    assert venv.action_space == gymnasium.spaces.Box(-1, 1, (2 if group == "ugv" else 1,))
    obs, rew, done, infos = venv.step(random_actions(venv, np.random.default_rng(0)))
    assert rew.shape == done.shape == (3 * n,) and len(infos) == 3 * n
    assert infos[n]["env_index"] == 1 and infos[n]["agent"] == f"{group}_0"
    key = "radius_error" if group == "uav" else "velocity_error"
    assert np.isfinite(infos[0][key]) and infos[0]["step"] == 1


def test_truncation_terminal_observation_and_reset():
    venv = make_vec_env("uav", n_envs=2, config=SHORT, seed=3)
    venv.reset()
    rng = np.random.default_rng(1)
    for k in range(1, SHORT.episode_steps + 1):
        obs, _, done, infos = venv.step(random_actions(venv, rng))
        if k < SHORT.episode_steps:
            assert not done.any()
            assert all(i == {} for i in infos)  # info_metrics off: nothing but at the end
            last = obs
    assert done.all()
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        term = info["terminal_observation"]
        assert term.shape == venv.observation_space.shape and term.dtype == np.float32
        assert not np.array_equal(term, last[i])  # the episode's last observation, not the k-1
    # each environment was reset from its own generator's second draw
    assert (venv.team.core.k == 0).all()
    for b in range(2):
        rng_b = np.random.default_rng(3 + b)
        sample_initial_state(SHORT, rng_b)
        second = sample_initial_state(SHORT, rng_b)
        np.testing.assert_array_equal(venv.team.core.ugv_pos[b], second["ugv_pos"])
        np.testing.assert_array_equal(venv.team.core.uav_pos[b], second["uav_pos"])
    box = venv.observation_space
    np.testing.assert_array_equal(obs, np.clip(obs, box.low, box.high))


def test_termination_resets_only_that_environment():
    """A collision ends one environment: its slots alone are done (not time-limit), the
    others continue; each environment matches the single-environment run of its seed."""
    kw = {
        "config": ReconConfig.paper(episode_steps=30),
        "terminate_on_collision": True,
        "uav_collision_radius": 1.0,
        "info_metrics": True,
    }
    venv = make_vec_env("uav", n_envs=3, seed=10, **kw)
    singles = [make_vec_env("uav", n_envs=1, seed=10 + b, **kw) for b in range(3)]
    obs = venv.reset()
    parts = [s.reset() for s in singles]
    np.testing.assert_array_equal(obs, np.concatenate(parts))
    zeros = np.zeros((12, 1), np.float32)
    partial = 0
    for _ in range(60):
        obs, rew, done, infos = venv.step(zeros)
        outs = [s.step(zeros[:4]) for s in singles]
        np.testing.assert_array_equal(obs, np.concatenate([o[0] for o in outs]))
        np.testing.assert_array_equal(rew, np.concatenate([o[1] for o in outs]))
        np.testing.assert_array_equal(done, np.concatenate([o[2] for o in outs]))
        per_env = done.reshape(3, 4)
        assert (per_env.all(axis=1) | ~per_env.any(axis=1)).all()  # all slots of an env
        if per_env.any() and not per_env.all():
            partial += 1
        for i in np.flatnonzero(done):
            truncated = infos[i]["step"] >= 30
            assert infos[i]["TimeLimit.truncated"] is truncated
    assert partial > 0


def test_autopilot_ugvs_follow_simulate():
    """With group="uav" the UGVs fly their reference controller: UAV actions do not matter
    to them, so their trajectory is simulate's for the same seed."""
    cfg = ReconConfig.paper(episode_steps=40)
    venv = make_vec_env("uav", n_envs=2, config=cfg, seed=5)
    venv.reset()
    rng = np.random.default_rng(0)
    traj = [venv.team.core.ugv_pos.copy()]
    for _ in range(cfg.episode_steps - 1):
        venv.step(random_actions(venv, rng))
        traj.append(venv.team.core.ugv_pos.copy())
    traj = np.stack(traj)
    for b in range(2):
        ref = simulate(cfg, seed=5 + b)
        np.testing.assert_array_equal(traj[:, b], ref.ugv_pos[: cfg.episode_steps])


def test_uav_autopilot_with_ugv_learners():
    """With group="ugv" the UAVs fly the analytic controller: zero UGV actions change the
    flock, but the UAVs keep acting as the reference team does on that flock."""
    cfg = ReconConfig.paper(episode_steps=20)
    venv = make_vec_env("ugv", n_envs=1, config=cfg, seed=2)
    venv.reset()
    team = BatchedTeam(cfg, 1, learners=("ugv",), normalize_actions=True)
    team.reset([np.random.default_rng(2)])
    for _ in range(10):
        venv.step(np.zeros((7, 2), np.float32))
        team.step({"ugv": np.zeros((1, 7, 2))})
        np.testing.assert_array_equal(venv.team.core.uav_pos, team.core.uav_pos)
    assert np.abs(team.world.uav_omega).max() > 0


def test_identical_seeds_identical_runs():
    def run(seed):
        venv = make_vec_env("uav", n_envs=2, config=SHORT, seed=seed)
        rng = np.random.default_rng(7)
        out = [venv.reset()]
        for _ in range(20):
            o, r, d, _ = venv.step(random_actions(venv, rng))
            out += [o, r, d]
        return out

    a, b, c = run(4), run(4), run(5)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_seed_method_matches_constructor_seed():
    venv = make_vec_env("uav", n_envs=2, config=SHORT, seed=0)
    seeds = venv.seed(9)
    assert seeds == [9] * 4 + [10] * 4
    np.testing.assert_array_equal(
        venv.reset(), make_vec_env("uav", n_envs=2, config=SHORT, seed=9).reset()
    )


def test_wrappers_and_vecenv_methods():
    venv = make_vec_env("uav", n_envs=2, config=SHORT, seed=0)
    assert venv.get_attr("group") == ["uav"] * 8
    assert venv.get_attr("n_envs", indices=[0, 1]) == [2, 2]
    assert venv.env_is_wrapped(gymnasium.Wrapper) == [False] * 8
    assert venv.env_method("seed", 3)[0] == venv.seed(3)
    venv.set_attr("note", "x")
    assert venv.get_attr("note") == ["x"] * 8
    with pytest.raises(ValueError):
        venv.set_attr("note", "y", indices=[0])
    assert venv.get_images() == [None] * 8
    wrapped = VecMonitor(VecNormalize(VecCheckNan(venv, raise_exception=True), gamma=0.99))
    wrapped.reset()
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(2 * SHORT.episode_steps):
        obs, rew, _, infos = wrapped.step(random_actions(wrapped, rng))
        assert np.isfinite(obs).all() and np.isfinite(rew).all()
        episodes += [i["episode"] for i in infos if "episode" in i]
    assert len(episodes) == 16 and all(e["l"] == SHORT.episode_steps for e in episodes)
    wrapped.close()


@pytest.mark.slow
def test_rgb_array_images():
    venv = make_vec_env("uav", n_envs=2, config=SHORT, seed=0, render_mode="rgb_array")
    venv.reset()
    images = venv.get_images()
    assert len(images) == 8 and images[0].shape[-1] == 3 and images[0].dtype == np.uint8
    venv.close()


def test_bad_arguments():
    with pytest.raises(ValueError, match="group"):
        make_vec_env("cat")
    with pytest.raises(ValueError, match="n_envs"):
        make_vec_env("uav", n_envs=0)
    with pytest.raises(ValueError, match="seed"):
        make_vec_env("uav", seed=-1)
    venv = make_vec_env("uav", n_envs=1, config=SHORT)
    venv.reset()
    with pytest.raises(ValueError, match="not finite"):
        venv.step(np.full((4, 1), np.nan, np.float32))


def test_actions_of_exactly_num_envs_by_dim():
    """Only (num_envs, dim) is an action array: transposed, flat, extra axes or a wrong count
    raise ValueError naming the expected shape, and nothing steps."""
    venv = make_vec_env("ugv", n_envs=3, config=SHORT, seed=0)  # 21 slots of Box(2,)
    venv.reset()
    before = pickle.dumps(venv.team.core.__dict__)
    rng = np.random.default_rng(0)
    good = random_actions(venv, rng)
    assert good.shape == (21, 2)
    for bad in (good.T, good.reshape(-1), good[..., None], good[:-1], good[None], good[:, :1]):
        with pytest.raises(ValueError, match=r"\(num_envs, dim\) = \(21, 2\)"):
            venv.step(bad)
        assert pickle.dumps(venv.team.core.__dict__) == before
    for bad in (good.astype(complex), good.astype(str), np.full((21, 2), None)):
        with pytest.raises(ValueError, match="dtype"):
            venv.step(bad)
    assert pickle.dumps(venv.team.core.__dict__) == before
    uav = make_vec_env("uav", n_envs=2, config=SHORT, seed=0)  # dim 1: (8,) is not accepted
    uav.reset()
    with pytest.raises(ValueError, match=r"\(8, 1\)"):
        uav.step(np.zeros(8, np.float32))
    twin = make_vec_env("ugv", n_envs=3, config=SHORT, seed=0)
    twin.reset()
    out = venv.step(good)
    ref = twin.step(good.astype(np.float64).tolist())  # a nested list of that shape is fine
    for x, y in zip(out[:3], ref[:3], strict=True):
        np.testing.assert_array_equal(x, y)


def test_non_finite_action_names_slot_agent_and_environment():
    venv = make_vec_env("uav", n_envs=3, config=SHORT, seed=0)
    venv.reset()
    before = pickle.dumps(venv.team.core.__dict__)
    acts = np.zeros((12, 1), np.float32)
    acts[9] = np.inf  # slot 9 = 2 * 4 + 1: uav_1 of environment 2
    with pytest.raises(ValueError, match=r"slot 9 \(agent 'uav_1' of environment 2\)"):
        venv.step(acts)
    assert pickle.dumps(venv.team.core.__dict__) == before
    single = make_vec_env("uav", n_envs=1, config=SHORT)
    single.reset()
    with pytest.raises(ValueError, match="'uav_3' of environment 0"):
        single.step(np.array([[0.0], [0.0], [0.0], [np.nan]]))


@pytest.mark.parametrize("algo", ["PPO", "A2C", "SAC"])
@pytest.mark.slow
def test_sb3_algorithms_step_the_vec_env(algo):
    """What SB3's algorithms pass for Box actions, (num_envs, dim), is what is accepted."""
    import stable_baselines3 as sb3

    kw = {
        "PPO": {"n_steps": 8, "batch_size": 8, "n_epochs": 1},
        "A2C": {"n_steps": 4},
        "SAC": {"learning_starts": 8, "batch_size": 16, "buffer_size": 200},
    }[algo]
    for group in ("uav", "ugv"):
        venv = make_vec_env(group, n_envs=1, config=SHORT, seed=0)
        model = getattr(sb3, algo)("MlpPolicy", venv, seed=0, device="cpu", **kw)
        model.learn(16 * venv.num_envs)
        assert model.num_timesteps >= 16 * venv.num_envs
        act, _ = model.predict(venv.reset())
        assert act.shape == (venv.num_envs, venv.dim)


def test_keywords_are_config_fields_and_task_options():
    """make_vec_env takes ReconConfig fields and TaskOptions fields as keywords, like the
    ParallelEnv and gymnasium.make; anything else is a TypeError listing the valid ones."""
    venv = make_vec_env("uav", n_envs=1, episode_steps=200, seed=0)
    assert venv.config == ReconConfig.paper(episode_steps=200)
    venv = make_vec_env("uav", config=SHORT, n_ugv=5, uav_collision_radius=0.5)
    assert venv.config.n_ugv == 5 and venv.config.episode_steps == 8
    assert venv.team.uav_collision_radius == 0.5 and venv.normalize_actions
    with pytest.raises(TypeError, match="episode_step'") as err:
        make_vec_env("uav", episode_step=200)
    for listed in ("episode_steps", "normalize_actions", "observation_fn", "info_metrics"):
        assert listed in str(err.value)
    physical = make_vec_env(
        "ugv", options=TaskOptions(normalize_actions=False, observation_dtype=np.float64)
    )
    box = physical.team.config.alpha_max
    assert physical.action_space == gymnasium.spaces.Box(-box, box, (2,), np.float32)
    assert physical.observation_space.dtype == np.float64
    assert physical.reset().dtype == np.float64
    assert make_vec_env("uav", reward_fn="uav_orbit").team.options.reward_fn == "uav_orbit"


# ---------------------------------------------------------------------- Gymnasium views
@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_registered_ids_pass_env_checkers(env_id):
    env = gymnasium.make(env_id, episode_steps=30)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checkers' warnings are failures here
        gym_check_env(env.unwrapped)
        sb3_check_env(env.unwrapped)
    env.close()


def test_uav_orbit_reference_action_reproduces_simulate():
    """UAV 2 learning, flying the reference action: the whole team is simulate's."""
    cfg = ReconConfig.paper(episode_steps=60)
    env = gymnasium.make("recon_env/UAVOrbit-v0", config=cfg, agent_index=2).unwrapped
    env.reset(seed=11)
    ref = simulate(cfg, seed=11)
    for k in range(cfg.episode_steps):
        act = env._team.reference_actions("uav")[0, 2] / cfg.omega_max
        _, reward, terminated, truncated, info = env.step(act.astype(np.float32))
        np.testing.assert_allclose(env._team.core.uav_pos[0], ref.uav_pos[k + 1], atol=1e-6)
        assert reward == pytest.approx(float(env._team.rewards()["uav"][0, 2]))
    assert truncated and not terminated
    assert set(info) >= {"radius_error", "min_separation", "avoiding", "omega", "step"}


def test_team_views_reward_is_group_mean():
    env = gymnasium.make("recon_env/UGVTeam-v0", episode_steps=10).unwrapped
    obs, _ = env.reset(seed=0)
    assert obs.shape == (7 * env.observation_space.shape[0] // 7,)
    _, reward, *_ = env.step(np.zeros(14, np.float32))
    assert reward == pytest.approx(float(env._team.rewards()["ugv"][0].mean()))
    flock = gymnasium.make("recon_env/UGVFlock-v0", agent_index=3, episode_steps=10).unwrapped
    flock.reset(seed=0)
    _, reward, *_ = flock.step(np.zeros(2, np.float32))
    assert reward == pytest.approx(float(flock._team.rewards()["ugv"][0, 3]))
    with pytest.raises(ValueError, match="agent_index"):
        gymnasium.make("recon_env/UAVOrbit-v0", agent_index=4)


def test_reference_actions_of_ugv_learners_match_autopilot():
    cfg = ReconConfig.paper(episode_steps=10)
    learn = BatchedTeam(cfg, 2, learners=("ugv",))
    auto = BatchedTeam(cfg, 2, learners=())
    for t in (learn, auto):
        t.reset([np.random.default_rng(s) for s in (0, 1)])
    for _ in range(5):
        np.testing.assert_array_equal(learn.reference_actions("ugv"), auto._ref_alpha)
        learn.step({"ugv": learn.reference_actions("ugv")})
        auto.step({})
    np.testing.assert_array_equal(learn.core.ugv_pos, auto.core.ugv_pos)
    assert learn.reference_actions("uav").shape == (2, 4, 1)


def test_views_with_physical_actions_reproduce_simulate():
    """normalize_actions=False: the physical box, and the reference action flies simulate."""
    cfg = ReconConfig.paper(episode_steps=20)
    env = gymnasium.make(
        "recon_env/UAVOrbit-v0", config=cfg, agent_index=1, normalize_actions=False
    ).unwrapped
    assert env.action_space == gymnasium.spaces.Box(-300.0, 300.0, (1,), np.float32)
    assert not env.normalize_actions
    env.reset(seed=3)
    ref = simulate(cfg, seed=3)
    for k in range(cfg.episode_steps):
        env.step(env._team.reference_actions("uav")[0, 1])
        np.testing.assert_allclose(env._team.core.uav_pos[0], ref.uav_pos[k + 1], atol=1e-9)
    team = gymnasium.make("recon_env/UGVTeam-v0", normalize_actions=False, episode_steps=5)
    assert team.action_space.high[0] == cfg.alpha_max and team.action_space.shape == (14,)


def test_views_reject_bad_actions_and_keywords():
    env = gymnasium.make("recon_env/UGVFlock-v0", episode_steps=10).unwrapped
    env.reset(seed=0)
    before = pickle.dumps(env._team.core.__dict__)
    for bad in (np.array([1j, 0]), np.array(["1.5", "0"]), np.zeros(3), np.array([np.nan, 0])):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    assert pickle.dumps(env._team.core.__dict__) == before
    with pytest.raises(TypeError, match="agent_idx") as err:
        gymnasium.make("recon_env/UGVFlock-v0", agent_idx=2)
    assert "agent_index" in str(err.value) and "normalize_actions" in str(err.value)


def test_infos_are_new_distinct_dicts_at_every_step():
    """Without info_metrics every slot's info is its own new empty dict (a caller writing
    into one changes no other slot and no later step); at an episode end only the slots of
    the ended environments get the end keys."""
    venv = make_vec_env("uav", n_envs=3, config=ReconConfig.paper(episode_steps=3), seed=0)
    venv.reset()
    assert venv.reset_infos == [{}] * 12
    assert len({id(i) for i in venv.reset_infos}) == 12
    acts = np.zeros((12, 1), np.float32)
    seen = []
    for _ in range(2):
        *_, infos = venv.step(acts)
        assert infos == [{}] * 12 and len({id(i) for i in infos}) == 12
        infos[0]["episode"] = {"r": 1.0}  # as VecMonitor would write (into a copy)
        seen.append(infos)
    assert all(info == {} for info in seen[0][1:]) and seen[1][0] == {"episode": {"r": 1.0}}
    *_, dones, infos = venv.step(acts)  # the third step ends every environment
    assert dones.all() and all("terminal_observation" in i for i in infos)
    *_, infos = venv.step(acts)
    assert infos == [{}] * 12
