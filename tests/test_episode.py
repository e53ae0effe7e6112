"""The episode rules written once (recon_env.task.episode.Episodes): every entry point's
trajectory over episodes that end and restart equals the task layer's, bit for bit, and the
task layer refuses bad arguments by name without changing anything."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from recon_env.envs.environment import ReconParallelEnv
from recon_env.envs.gym_envs import ReconSingleAgentEnv
from recon_env.sim.config import ReconConfig
from recon_env.task.episode import Episodes, env_generators, global_state, state_dim, state_space
from recon_env.task.team import ACTION_DIM, BatchedTeam, TaskOptions

K = 9  # steps per episode: every run below crosses several episode ends
PLAIN = ReconConfig.paper(episode_steps=K)
#: a UAV lost at step 3, a UGV failed at step 5: agents leave before the episode ends
FAULTS = PLAIN.replace(uav_lost=1, uav_lost_step=3, ugv_failure=2, ugv_failure_step=5)
#: collisions end episodes before the time limit (UAVs closer than 300 m: at once)
COLLIDE = {"terminate_on_collision": True, "uav_collision_radius": 300.0}
CASES = {"plain": (PLAIN, {}), "faults": (FAULTS, {}), "collisions": (PLAIN, COLLIDE)}
STEPS = 2 * K + 3
GROUPS = ("ugv", "uav")


def _actions(rng: np.random.Generator, B: int, cfg: ReconConfig, groups) -> dict:
    """Random raw actions of ``groups``, some outside [-1, 1] (clipped)."""
    n = {"ugv": cfg.n_ugv, "uav": cfg.n_uav}
    return {g: rng.uniform(-1.3, 1.3, (B, n[g], ACTION_DIM[g])) for g in groups}


def _episodes(cfg, opts, B, learners, seed, mask_inactive=False) -> Episodes:
    team = BatchedTeam(cfg, B, learners=learners, options=TaskOptions(**opts))
    episodes = Episodes(team, seed=seed, mask_inactive=mask_inactive)
    episodes.reset()
    return episodes


@pytest.mark.parametrize("case", CASES)
def test_parallel_env_is_the_task_layer(case):
    cfg, opts = CASES[case]
    env = ReconParallelEnv(config=cfg, **opts)
    obs, _ = env.reset(seed=3)
    ref = _episodes(cfg, opts, 1, ("ugv", "uav"), 3, mask_inactive=True)
    names = ref.team.names
    ends, kinds, fewest = 0, set(), 11
    rng = np.random.default_rng(0)
    for _ in range(STEPS):
        acts = _actions(rng, 1, cfg, ("ugv", "uav"))
        live = list(env.agents)
        fewest = min(fewest, len(live))
        for g in ("ugv", "uav"):  # the observations before this step
            for i, a in enumerate(names[g]):
                if a in live:
                    assert obs[a].tobytes() == ref.team.api_observations()[g][0, i].tobytes()
        act = {a: acts[g][0, i] for g in acts for i, a in enumerate(names[g]) if a in live}
        obs, rew, term, trunc, _ = env.step(act)
        state = env.state()
        step = ref.step(acts, auto_reset=True)
        agent = ref.agent_ends(step.terminated, step.truncated, step.alive)
        last = step.observations if step.reset_ids is None else step.terminal_observations
        assert set(rew) == set(live)
        for g in ("ugv", "uav"):
            for i, a in enumerate(names[g]):
                if a not in live:
                    continue
                assert rew[a] == step.rewards[g][0, i]
                assert obs[a].tobytes() == last[g][0, i].tobytes()
                assert term[a] == agent[g][0][0, i] and trunc[a] == agent[g][1][0, i]
        assert (not env.agents) == bool(step.done[0])
        if step.done[0]:
            ends += 1
            kinds.add("terminated" if step.terminated[0] else "truncated")
            obs, _ = env.reset()  # the environment's generator continues, as the task layer's
            assert step.reset_ids.tolist() == [0]
        else:
            assert state.tobytes() == ref.state()[0].tobytes()
    assert ends >= 2
    assert kinds == {"terminated" if opts else "truncated"}
    assert fewest == (9 if case == "faults" else 11)  # a UGV and a UAV left their episodes


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("group", ["uav", "ugv"])
def test_gymnasium_team_view_is_the_task_layer(case, group):
    cfg, opts = CASES[case]
    env = ReconSingleAgentEnv(group, team=True, config=cfg, **opts)
    obs, _ = env.reset(seed=5)
    ref = _episodes(cfg, opts, 1, (group,), 5)
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(STEPS):
        assert obs.tobytes() == ref.team.api_observations()[group][0].reshape(-1).tobytes()
        acts = _actions(rng, 1, cfg, (group,))
        obs, reward, terminated, truncated, _ = env.step(acts[group][0].reshape(-1))
        step = ref.step(acts)
        assert reward == float(step.rewards[group][0].mean())
        assert (terminated, truncated) == (bool(step.terminated[0]), bool(step.truncated[0]))
        assert obs.tobytes() == step.observations[group][0].reshape(-1).tobytes()
        if terminated or truncated:
            ends += 1
            ref.reset_done(step)
            obs, _ = env.reset()
    assert ends >= 2


@pytest.mark.parametrize("case", CASES)
def test_sb3_vec_env_is_the_task_layer_with_auto_reset(case):
    pytest.importorskip("stable_baselines3")
    from recon_env.envs.sb3 import make_vec_env

    cfg, opts = CASES[case]
    venv = make_vec_env("uav", n_envs=2, config=cfg, seed=7, **opts)
    obs = venv.reset()
    ref = _episodes(cfg, opts, 2, ("uav",), 7)
    assert obs.tobytes() == ref.team.api_observations()["uav"].reshape(8, -1).tobytes()
    rng = np.random.default_rng(2)
    ends = 0
    for _ in range(STEPS):
        acts = _actions(rng, 2, cfg, ("uav",))
        obs, rewards, dones, infos = venv.step(acts["uav"].reshape(8, 1).astype(np.float32))
        step = ref.step({"uav": acts["uav"].astype(np.float32)}, auto_reset=True)
        assert rewards.tobytes() == step.rewards["uav"].reshape(-1).astype(np.float32).tobytes()
        np.testing.assert_array_equal(dones, np.repeat(step.done, 4))
        assert obs.tobytes() == step.observations["uav"].reshape(8, -1).tobytes()
        if step.reset_ids is not None:
            ends += len(step.reset_ids)
            last = step.terminal_observations["uav"].reshape(8, -1)
            for i in np.flatnonzero(dones):
                assert infos[i]["terminal_observation"].tobytes() == last[i].tobytes()
                assert infos[i]["TimeLimit.truncated"] == bool(step.truncated[i // 4])
    assert ends >= 4


@pytest.mark.parametrize("case", CASES)
@pytest.mark.slow
def test_torchrl_rollout_with_partial_resets_is_the_task_layer(case):
    torch = pytest.importorskip("torch")
    pytest.importorskip("torchrl")
    from recon_env.envs.torchrl import ReconTorchRLEnv

    cfg, opts = CASES[case]
    env = ReconTorchRLEnv(n_envs=2, config=cfg, seed=11, **opts)
    torch.manual_seed(0)
    td = env.rollout(STEPS, break_when_any_done=False)  # TorchRL resets the done envs
    ref = _episodes(cfg, opts, 2, ("ugv", "uav"), 11, mask_inactive=True)
    ends = 0
    for t in range(STEPS):
        now = td[:, t]
        for g in ("ugv", "uav"):
            assert now[g, "observation"].numpy().tobytes() == (
                ref.team.api_observations()[g].tobytes()
            )
        assert now["state"].numpy().tobytes() == ref.state().tobytes()
        mask = ref.mask()
        step = ref.step({g: now[g, "action"].numpy() for g in ("ugv", "uav")})
        nxt = now["next"]
        for g in ("ugv", "uav"):
            assert nxt[g, "observation"].numpy().tobytes() == step.observations[g].tobytes()
            r = step.rewards[g].astype(np.float32)[..., None]
            assert nxt[g, "reward"].numpy().tobytes() == r.tobytes()
            np.testing.assert_array_equal(now[g, "mask"].numpy(), mask[g])
        np.testing.assert_array_equal(nxt["terminated"].numpy()[:, 0], step.terminated)
        np.testing.assert_array_equal(nxt["truncated"].numpy()[:, 0], step.truncated)
        np.testing.assert_array_equal(nxt["done"].numpy()[:, 0], step.done)
        ref.reset_done(step)
        ends += 0 if step.reset_ids is None else len(step.reset_ids)
    assert ends >= 4


def test_soak_resets_the_environments_the_task_layer_ends():
    from recon_env.eval.soak import soak

    cfg = FAULTS.replace(packet_loss=0.2)
    result = soak(cfg, envs=3, steps=2 * K + 1, seed=4)
    team = BatchedTeam(cfg, 3, normalize_actions=True)
    ref = Episodes(team, rngs=[np.random.default_rng([4, b]) for b in range(3)])
    ref.reset()
    act_rng, resets = np.random.default_rng([4, 2**31]), 0
    for _ in range(2 * K + 1):
        step = ref.step(_actions(act_rng, 3, cfg, ("ugv", "uav")), auto_reset=True)
        resets += 0 if step.reset_ids is None else len(step.reset_ids)
    assert result.resets == resets == 6


@pytest.mark.parametrize("case", CASES)
@pytest.mark.slow
def test_rllib_vector_env_is_the_task_layer_with_auto_reset(case):
    pytest.importorskip("ray.rllib", reason="the rllib extra (ray[rllib]) is not installed")
    from recon_env.envs.rllib import ReconVectorEnv

    cfg, opts = CASES[case]
    B, seed, w = 3, 6, 2
    options = TaskOptions(normalize_actions=True, **opts)
    env_config = {"config": cfg, "options": options, "seed": seed}
    env = ReconVectorEnv(env_config, num_envs=B, worker_index=w)
    dicts = ReconVectorEnv(env_config, num_envs=B, worker_index=w)  # RLlib's dict API
    obs = env.reset_arrays()
    dict_obs, _ = dicts.reset()
    team = BatchedTeam(cfg, B, options=options)
    ref = Episodes(
        team, rngs=[np.random.default_rng([seed, w, b]) for b in range(B)], mask_inactive=True
    )
    ref.reset()
    names = ref.team.names
    left = 0
    rng = np.random.default_rng(3)
    ends = 0
    for _ in range(STEPS):
        for g in ("ugv", "uav"):
            now = ref.team.api_observations()[g]
            assert obs[g].tobytes() == now.tobytes()
            for b in range(B):
                for i, a in enumerate(names[g]):
                    if a in dict_obs[b]:
                        assert dict_obs[b][a].tobytes() == now[b, i].tobytes()
        acts = {g: a.astype(np.float32) for g, a in _actions(rng, B, cfg, GROUPS).items()}
        acting = ref.mask()
        out = env.step_arrays(acts)
        per_env = [  # RLlib sends actions of the acting agents only
            {a: acts[g][b, i] for g in GROUPS for i, a in enumerate(names[g]) if acting[g][b, i]}
            for b in range(B)
        ]
        dict_obs, dict_rew, terms, truncs, infos = dicts.step(per_env)
        step = ref.step({g: np.clip(a, -1.0, 1.0) for g, a in acts.items()}, auto_reset=True)
        agent = ref.agent_ends(step.terminated, step.truncated, step.alive)
        last = step.observations if step.reset_ids is None else step.terminal_observations
        for g in GROUPS:
            assert out["raw_reward"][g].tobytes() == step.rewards[g].tobytes()
            assert out["reward"][g].tobytes() == step.rewards[g].astype(np.float32).tobytes()
            assert out["obs"][g].tobytes() == step.observations[g].tobytes()
            assert out["final_obs"][g].tobytes() == last[g].tobytes()
            for b in range(B):
                assert terms[b]["__all__"] == step.terminated[b]
                assert truncs[b]["__all__"] == step.truncated[b]
                for i, a in enumerate(names[g]):
                    # an agent that was not acting in the step is absent from its results
                    assert (a in dict_rew[b]) == (a in terms[b]) == bool(acting[g][b, i])
                    # the observations: of the agents acting next, and the last one of an
                    # agent that just ended (its vehicle went down)
                    nxt = ref.mask()[g][b, i] if step.done[b] else acting[g][b, i]
                    assert (a in dict_obs[b]) == bool(nxt)
                    if a in dict_obs[b]:
                        assert dict_obs[b][a].tobytes() == step.observations[g][b, i].tobytes()
                    if not acting[g][b, i]:
                        continue
                    left += bool(agent[g][0][b, i] and not step.done[b])
                    assert dict_rew[b][a] == np.float32(step.rewards[g][b, i])
                    assert terms[b][a] == agent[g][0][b, i] and truncs[b][a] == agent[g][1][b, i]
                    if step.done[b]:
                        final = infos[b]["final_observation"][a]
                        assert final.tobytes() == last[g][b, i].tobytes()
        np.testing.assert_array_equal(out["terminated"], step.terminated)
        np.testing.assert_array_equal(out["truncated"], step.truncated)
        obs = out["obs"]
        ends += 0 if step.reset_ids is None else len(step.reset_ids)
    assert ends >= 2 * B
    # per environment the lost UAV (step 3) leaves 3 episodes, the failed UGV (step 5) 2
    assert left == (5 * B if case == "faults" else 0)
    assert env.team.core.k.tobytes() == ref.team.core.k.tobytes()


# ---------------------------------------------------------------------- the rules themselves
def test_seeding_is_one_generator_per_environment_from_the_base_seed():
    ref = [np.random.default_rng(10 + b).random() for b in range(3)]
    assert [g.random() for g in env_generators(10, 3)] == ref
    a = _episodes(PLAIN, {}, 3, ("uav",), 10)
    singles = [_episodes(PLAIN, {}, 1, ("uav",), 10 + b) for b in range(3)]
    for b, one in enumerate(singles):
        assert a.team.core.uav_pos[b].tobytes() == one.team.core.uav_pos[0].tobytes()
    fresh = Episodes(BatchedTeam(PLAIN, 2))
    fresh.reset()  # never seeded: fresh entropy, recorded
    assert isinstance(fresh.seed, int) and fresh.seed >= 0
    again = Episodes(BatchedTeam(PLAIN, 2), seed=fresh.seed)
    again.reset()
    assert again.team.core.uav_pos.tobytes() == fresh.team.core.uav_pos.tobytes()


def test_partial_auto_reset_keeps_the_other_environments_running():
    team = BatchedTeam(PLAIN.replace(episode_steps=4), 2, learners=())
    episodes = Episodes(team, seed=0)
    episodes.reset()
    episodes.step({})
    episodes.reset([1])  # environment 1 restarts: its episode ends one step later
    ended = []
    for _ in range(4):
        step = episodes.step({}, auto_reset=True)
        ended.append(None if step.reset_ids is None else step.reset_ids.tolist())
    assert ended == [None, None, [0], [1]]
    np.testing.assert_array_equal(team.core.k, [1, 0])


def test_global_state_is_the_parallel_env_state_and_in_its_box():
    env = ReconParallelEnv(config=PLAIN)
    env.reset(seed=1)
    s = global_state(env.core, PLAIN)
    assert s.shape == (1, state_dim(PLAIN)) and s.dtype == np.float32
    assert s[0].tobytes() == env.state().tobytes() and state_space(PLAIN).contains(s[0])
    from recon_env.task import state

    assert state.global_state is global_state  # one definition under both names


# ---------------------------------------------------------------------- refusals
def test_refuses_a_team_that_is_not_a_batched_team():
    with pytest.raises(TypeError, match="team must be a BatchedTeam, got ReconParallelEnv"):
        Episodes(ReconParallelEnv())


@pytest.mark.parametrize("n", [0, 1, 3])
def test_refuses_a_generator_count_other_than_the_batch(n):
    with pytest.raises(ValueError, match=f"rngs: 2 generators, got {n}"):
        Episodes(BatchedTeam(PLAIN, 2), rngs=[np.random.default_rng(0)] * n)


@pytest.mark.parametrize("bad", [0, None, "rng", np.random.RandomState(0), np.random.PCG64(0)])
def test_refuses_generators_that_are_not_generators_naming_the_slot(bad):
    with pytest.raises(TypeError, match=r"rngs\[1\]: a numpy.random.Generator"):
        Episodes(BatchedTeam(PLAIN, 2), rngs=[np.random.default_rng(0), bad])
    episodes = _episodes(PLAIN, {}, 2, ("uav",), 4)
    rngs, before = episodes.rngs, episodes.team.core.uav_pos.copy()
    for generators in ([np.random.default_rng(0), bad], [np.random.default_rng(0)] * 3):
        with pytest.raises((TypeError, ValueError), match="rngs"):
            episodes.set_rngs(generators)
        assert episodes.rngs is rngs and episodes.seed == 4  # nothing changed
    episodes.reset()
    again = _episodes(PLAIN, {}, 2, ("uav",), 4)
    again.reset()
    assert episodes.team.core.uav_pos.tobytes() == again.team.core.uav_pos.tobytes()
    assert not np.array_equal(episodes.team.core.uav_pos, before)


def test_set_rngs_reseeds_the_next_resets_with_the_given_generators():
    episodes = _episodes(PLAIN, {}, 3, ("uav",), 4)
    episodes.set_rngs([np.random.default_rng([9, b]) for b in range(3)])
    assert episodes.seed is None
    episodes.reset([1])  # a partial reset draws from its own environment's generator
    ref = Episodes(BatchedTeam(PLAIN, 3), rngs=[np.random.default_rng([9, b]) for b in range(3)])
    ref.reset()
    assert episodes.team.core.uav_pos[1].tobytes() == ref.team.core.uav_pos[1].tobytes()
    assert not np.array_equal(episodes.team.core.uav_pos[0], ref.team.core.uav_pos[0])


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True, [1], float("nan"), 2.0])
def test_refuses_bad_seeds_naming_the_seed(seed):
    episodes = Episodes(BatchedTeam(PLAIN, 2), seed=4)
    with pytest.raises(ValueError, match="seed must be a non-negative int"):
        episodes.set_seed(seed)
    assert episodes.seed == 4  # the generators are kept
    with pytest.raises(ValueError, match="seed must be a non-negative int"):
        Episodes(BatchedTeam(PLAIN, 1), seed=seed)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step"):
        Episodes(BatchedTeam(PLAIN, 1), seed=0).step({})


@pytest.mark.parametrize(
    ("ids", "match"), [([2], "out of range"), ([0, 0], "more than once"), ([0.5], "integers")]
)
def test_bad_env_ids_are_refused_before_anything_changes(ids, match):
    episodes = _episodes(PLAIN, {}, 2, ("uav",), 0)
    before = pickle.dumps(episodes.team.core.__dict__)
    with pytest.raises(ValueError, match=rf"env_ids.*{match}"):
        episodes.reset(ids)
    assert pickle.dumps(episodes.team.core.__dict__) == before


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_bad_actions_raise_naming_the_agent_and_change_nothing(bad):
    episodes = _episodes(FAULTS, {}, 2, ("uav",), 0, mask_inactive=True)
    before = pickle.dumps(episodes.team.core.__dict__)
    acts = _actions(np.random.default_rng(0), 2, FAULTS, ("uav",))
    acts["uav"][1, 2, 0] = bad
    with pytest.raises(ValueError, match="agent 'uav_2' in environment 1 is not finite"):
        episodes.step(acts)
    with pytest.raises(ValueError, match=r"uav actions have shape \(2, 4\)"):
        episodes.step({"uav": np.zeros((2, 4))})
    assert pickle.dumps(episodes.team.core.__dict__) == before


def test_inactive_agents_actions_are_ignored_and_earn_nothing():
    """A lost UAV's action (NaN included) is ignored with mask_inactive; its reward is 0."""
    cfg = FAULTS.replace(episode_steps=50)
    episodes = _episodes(cfg, {}, 1, ("uav",), 0, mask_inactive=True)
    for _ in range(4):  # the UAV is lost at step 3
        step = episodes.step({"uav": np.zeros((1, 4, 1))})
    assert episodes.mask()["uav"].tolist() == [[True, False, True, True]]
    nan = np.zeros((1, 4, 1))
    nan[0, 1] = np.nan
    step = episodes.step({"uav": nan})
    assert step.rewards["uav"][0, 1] == 0.0 and np.all(step.rewards["uav"][0, [0, 2, 3]] != 0)
    term, trunc = episodes.agent_ends(step.terminated, step.truncated)["uav"]
    assert term.tolist() == [[False, True, False, False]] and not trunc.any()


def test_infos_of_an_auto_reset_step_are_the_last_step_of_the_episode():
    """The slot infos asked of a step are built before its auto-reset: at an episode end they
    describe step K of the ended episode, while the observations are the new episode's."""
    episodes = _episodes(PLAIN, {}, 2, ("uav",), 3)
    extra = {"env_index": [0] * 4 + [1] * 4}
    for _ in range(K):
        step = episodes.step({"uav": np.zeros((2, 4, 1))}, infos="uav", info_extra=extra)
        episodes.reset_done(step)
    assert step.reset_ids.tolist() == [0, 1]
    assert [i["step"] for i in step.infos] == [K] * 8
    assert [i["env_index"] for i in step.infos] == extra["env_index"]
    np.testing.assert_array_equal(episodes.team.core.k, [0, 0])
    first = _episodes(PLAIN, {}, 2, ("uav",), 3)  # the second episodes continue the generators
    assert step.observations["uav"].tobytes() != first.team.api_observations()["uav"].tobytes()
    assert step.terminal_observations["uav"].shape == step.observations["uav"].shape


def test_timings_split_the_step_into_simulation_and_hooks():
    episodes = _episodes(PLAIN, {}, 2, ("uav",), 0)
    timings: dict[str, float] = {}
    for _ in range(3):
        episodes.step({"uav": np.zeros((2, 4, 1))}, timings=timings)
    assert set(timings) == {"simulate", "hooks"} and all(v > 0 for v in timings.values())


def test_agent_episode_is_one_environment_by_name_and_refuses_bad_use():
    """AgentEpisode (the ParallelEnv's rules): a team of one environment only; no step
    before a reset or after the end; an unknown, missing or malformed action raises naming
    the agent with nothing changed; the returned dicts are new at every step."""
    from recon_env.task.episode import AgentEpisode

    with pytest.raises(ValueError, match="one environment, not 2"):
        AgentEpisode(BatchedTeam(PLAIN, 2, options=TaskOptions()))
    episode = AgentEpisode(BatchedTeam(PLAIN, 1, learners=("uav",), options=TaskOptions()))
    assert episode.possible_agents == ["uav_0", "uav_1", "uav_2", "uav_3"]
    with pytest.raises(RuntimeError, match="call reset"):
        episode.step({})
    obs, infos = episode.reset(0, {})
    assert list(obs) == list(infos) == episode.agents == episode.possible_agents
    zeros = {a: np.zeros(1, np.float32) for a in episode.agents}
    before = pickle.dumps(episode.team.core.__dict__)
    bad_cases = [
        ({**zeros, "ugv_0": np.zeros(2)}, "'ugv_0' \\(its group 'ugv' is not a learner"),
        ({**zeros, "": np.zeros(1)}, "unknown agent ''"),
        ({k: v for k, v in zeros.items() if k != "uav_2"}, "missing action for agent 'uav_2'"),
        ({**zeros, "uav_1": np.zeros(2)}, "'uav_1' has shape \\(2,\\)"),
        ({**zeros, "uav_3": np.array(["0.5"])}, "'uav_3' has dtype"),
        ({**zeros, "uav_0": np.array([np.nan])}, "'uav_0' is not finite"),
    ]
    for bad, message in bad_cases:
        with pytest.raises(ValueError, match=message):
            episode.step(bad)
        assert pickle.dumps(episode.team.core.__dict__) == before
    first = episode.step(zeros)
    second = episode.step(zeros)
    for a, b in zip(first, second, strict=True):
        assert a is not b and a.keys() == b.keys()
    assert all(first[0][a] is not second[0][a] for a in episode.agents)
    for _ in range(K - 2):
        *_, truncations, _ = episode.step(zeros)
    assert all(truncations.values()) and episode.agents == [] and episode.done
    with pytest.raises(RuntimeError, match="episode is over"):
        episode.step(zeros)
