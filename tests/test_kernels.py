"""The compiled kernels: one implementation per equation, exact against the
observation path, the same bits serial and parallel, slot tables without N^2 work."""

import subprocess
import sys

import numba
import numpy as np
import pytest

from recon_env import ReconConfig, ReconCore, ReconParallelEnv, simulate, simulate_batch
from recon_env.sim import kernels as kn
from recon_env.sim.core import ugv_slots
from recon_env.task.body_frame import (
    SLOT_WIDTH,
    UAV_BODY_FIELDS,
    UAVBodyFrameObservation,
    uav_body_features,
)
from recon_env.task.controllers import CoreAutopilot, uav_action_from_obs, ugv_action_from_obs
from recon_env.task.hooks import (
    OnBoardObservation,
    ShapedUAVReward,
    TeamReward,
    UAVOrbitReward,
    UGVFlockReward,
)
from recon_env.task.observations import OnBoardObserver, uav_layout, ugv_layout
from recon_env.task.team import BatchedTeam

CONFIGS = {
    "paper": {},
    "ring": {"graph": "ring"},
    "knearest": {"graph": "knearest", "knn_k": 2},
    "own-current": {"own_state": "current", "delay_compensation": False},
    "latency-distance": {"actuation_latency": 1, "avoidance_trigger": "distance"},
    "faults": {
        "packet_loss": 0.3,
        "ugv_failure": 2,
        "ugv_failure_step": 40,
        "forget_after": 15,
        "uav_lost": 1,
        "uav_lost_step": 60,
    },
}


@pytest.mark.parametrize("name", CONFIGS)
def test_autopilot_equals_the_policies_acting_from_observations(name):
    """CoreAutopilot reads the tables directly; its actions must be bit for bit those of the
    reference controllers acting from the materialized float64 observations."""
    cfg = ReconConfig.paper(**CONFIGS[name])
    core = ReconCore(cfg, 3)
    core.reset([np.random.default_rng(s) for s in (0, 1, 2)])
    auto, observer = CoreAutopilot(cfg), OnBoardObserver(cfg)
    rng = np.random.default_rng(7)
    for k in range(120):
        alpha = auto.ugv(core)
        omega, active = auto.uav(core)
        np.testing.assert_array_equal(alpha, ugv_action_from_obs(observer.ugv(core), cfg))
        w_obs, a_obs = uav_action_from_obs(observer.uav(core), cfg)
        np.testing.assert_array_equal(omega, w_obs)
        np.testing.assert_array_equal(active, a_obs)
        if k % 3 == 0:  # leave the reference trajectory now and then
            alpha = alpha + rng.normal(0, 5, alpha.shape)
        core.advance(alpha, omega)


@pytest.mark.slow
def test_parallel_kernels_give_the_bits_of_single_environments():
    """B >= PARALLEL_MIN_BATCH runs the prange builds; each environment must still be the
    single-environment run of its seed, bit for bit (batched = B single runs)."""
    cfg = ReconConfig.paper(packet_loss=0.2, forget_after=10)
    B = kn.PARALLEL_MIN_BATCH + 3
    batch = simulate_batch(cfg, seeds=list(range(B)), steps=150)
    for b in (0, 17, B - 1):
        single = simulate(cfg, seed=b, steps=150)
        for field in ("ugv_pos", "ugv_vel", "ugv_centroid_est", "uav_pos", "uav_omega"):
            np.testing.assert_array_equal(getattr(batch[b], field), getattr(single, field))


def test_kernel_offsets_match_the_documented_layouts():
    for cfg in (ReconConfig.paper(), ReconConfig.paper(graph="ring", n_ugv=9, d=(5.0,))):
        S, J = ugv_slots(cfg), max(cfg.n_uav - 1, 0)
        lay, ulay = ugv_layout(cfg), uav_layout(cfg)
        o_pos, o_vel, o_cen, o_age, o_mask, D = kn.ugv_offsets(S)
        assert (lay["nbr_pos"].start, lay["nbr_vel"].start, lay["nbr_cen"].start) == (
            o_pos,
            o_vel,
            o_cen,
        )
        assert (lay["nbr_age"].start, lay["nbr_mask"].start, lay["nbr_mask"].stop) == (
            o_age,
            o_mask,
            D,
        )
        assert (lay["vel"].start, lay["cen"].start, lay["own_pos"].start) == (0, 2, 4)
        assert (lay["own_vel"].start, lay["own_age"].start) == (6, 8)
        u_pos, u_vel, u_mask, UD = kn.uav_offsets(J)
        assert (ulay["other_pos"].start, ulay["other_vel"].start) == (u_pos, u_vel)
        assert (ulay["other_mask"].start, ulay["other_mask"].stop) == (u_mask, UD)
        assert [ulay[k].start for k in ("delta", "delta_prev", "heading", "dc", "radius")] == [
            0,
            2,
            4,
            6,
            8,
        ]


@pytest.mark.slow
def test_sparse_graphs_have_slot_tables_not_n_squared():
    """N = 200 on a degree-6 circulant graph: tables and observations grow with N * 6."""
    n = 200
    idx = np.arange(n)
    off = (idx[:, None] - idx[None, :]) % n
    adj = np.isin(off, (1, 2, 3, n - 3, n - 2, n - 1)).astype(int)
    cfg = ReconConfig.paper(
        n_ugv=n, d=(), graph="matrix", adjacency=adj, ugv_min_separation=0.0,
        ugv_pos_range=(-9.0, 9.0),
    )  # fmt: skip
    team = BatchedTeam(cfg, 2, learners=("ugv",))
    team.reset([np.random.default_rng(0), np.random.default_rng(1)])
    core = team.core
    assert core.S == 6
    assert core.slot_pos.shape == (2, n, 7, 2) and core.slot_stamp.shape == (2, n, 7)
    assert core.nbr.shape == (1, n, 6)  # one graph shared by the environments
    assert team.observations()["ugv"].shape == (2, n, 9 + 8 * 6)
    # the slot of each neighbour holds what it broadcast (M1): at k = N - 1 UGV j last
    # broadcast at k = j, so every slot is stamped with its neighbour's index
    for _ in range(n - 1):
        team.step({"ugv": team.reference_actions("ugv")})
    stamps = core.slot_stamp[0, :, 1:]
    np.testing.assert_array_equal(stamps, core.nbr[0])  # UGV j broadcast at k = j
    np.testing.assert_array_equal(core.slot_stamp[0, :, 0], idx)


def test_dense_tables_are_the_slot_tables_scattered():
    cfg = ReconConfig.paper(graph="ring")
    core = ReconCore(cfg, 2)
    core.reset([np.random.default_rng(3), np.random.default_rng(4)])
    for _ in range(5):
        core.advance(np.ones((2, 7, 2)), np.zeros((2, 4)))
    tab, nbr = core.tab_pos, core.nbr[0]
    for i in range(7):
        np.testing.assert_array_equal(tab[:, i, i], core.slot_pos[:, i, 0])
        for q in range(2):
            np.testing.assert_array_equal(tab[:, i, nbr[i, q]], core.slot_pos[:, i, 1 + q])
    # never heard: the initial state, stamp 0
    np.testing.assert_array_equal(tab[:, 0, 3], core.ugv_init[:, 0, 3])
    assert (core.tab_stamp[:, 0, 3] == 0).all()


@pytest.mark.slow
def test_missing_numba_is_a_clear_error():
    code = (
        "import sys; sys.modules['numba'] = None\n"
        "try:\n    import recon_env.sim.kernels\nexcept ImportError as e:\n    print(e)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert "recon-env needs numba" in out and "pip install" in out


def test_prepare_kernel_names_the_first_bad_agent():
    """(B, n, dim) actions: the first non-finite agent as b n + i, else the clipped, scaled
    actions and the clip flags, from float64 and from float32 alike."""
    out, over = np.empty((2, 3, 2)), np.empty((2, 3), dtype=bool)
    raw = np.array([[[0.5, -2.0], [0.0, 0.0], [1.0, 1.0]], [[0.0, 0.0], [np.nan, 0.0], [1.0, 1.0]]])
    assert kn.prepare_kernel(out, over, raw, 1.0, 3.0) == 4  # environment 1, agent 1
    raw[1, 1, 0] = 0.25
    for arr in (raw, raw.astype(np.float32)):
        assert kn.prepare_kernel(out, over, arr, 1.0, 3.0) == -1
        np.testing.assert_array_equal(
            out, [[[1.5, -3.0], [0.0, 0.0], [3.0, 3.0]], [[0.0, 0.0], [0.75, 0.0], [3.0, 3.0]]]
        )
        np.testing.assert_array_equal(over, [[True, False, False], [False, False, False]])


class _PlainObservation(OnBoardObservation):
    """The default observation through the generic hook path (not the exact class)."""


class _PlainTeamReward(TeamReward):
    """The default rewards through the generic hook path (not the exact class)."""


def _assert_same_episodes(fused, plain, seed, action_seed):
    """Run two ParallelEnvs through one episode with the same random actions; every output
    (observations, rewards, terminations, truncations, infos) bit for bit equal."""
    out_f, out_p = fused.reset(seed=seed), plain.reset(seed=seed)
    rng = np.random.default_rng(action_seed)
    while True:
        for a, b in zip(out_f, out_p, strict=True):
            assert a.keys() == b.keys()
            for agent in a:
                if isinstance(a[agent], dict):
                    assert a[agent].keys() == b[agent].keys()
                    for key in a[agent]:
                        np.testing.assert_array_equal(a[agent][key], b[agent][key], key)
                else:
                    np.testing.assert_array_equal(a[agent], b[agent], agent)
        if not fused.agents:
            break
        acts = {a: fused.action_space(a).sample() * rng.uniform() for a in fused.agents}
        out_f, out_p = fused.step(acts), plain.step(acts)


@pytest.mark.parametrize(
    ("overrides", "learners", "reward"),
    [
        ({}, ("ugv", "uav"), None),
        ({"graph": "ring", "packet_loss": 0.2}, ("uav",), None),
        ({"ugv_failure": 1, "ugv_failure_step": 30, "uav_lost": 2, "uav_lost_step": 50},
         ("ugv",), None),
        ({}, ("ugv", "uav"), "shared"),
    ],
)  # fmt: skip
@pytest.mark.slow
def test_fused_builtin_hooks_equal_the_generic_hook_path(overrides, learners, reward):
    """With the built-in hooks a step's outputs come from one compiled pass; they must be bit
    for bit what the hooks compute when called (observations, rewards, infos, episode ends)."""
    cfg = ReconConfig.paper(episode_steps=120, **overrides)
    if reward == "shared":
        fused_reward = TeamReward(uav=UAVOrbitReward(shared=True), ugv=UGVFlockReward(shared=True))
    else:
        fused_reward = TeamReward()
    plain_reward = _PlainTeamReward(uav=fused_reward.uav, ugv=fused_reward.ugv)
    fused = ReconParallelEnv(cfg, learners=learners, reward_fn=fused_reward)
    plain = ReconParallelEnv(
        cfg, learners=learners, observation_fn=_PlainObservation(), reward_fn=plain_reward
    )
    assert fused._team._fused and not plain._team._fused
    _assert_same_episodes(fused, plain, seed=3, action_seed=0)


@pytest.mark.slow
def test_fused_vec_env_equals_the_generic_hook_path():
    from recon_env.envs.sb3 import make_vec_env

    cfg = ReconConfig.paper(episode_steps=40)
    fused = make_vec_env("uav", n_envs=40, config=cfg, info_metrics=True)
    plain = make_vec_env(
        "uav", n_envs=40, config=cfg, info_metrics=True, observation_fn=_PlainObservation(),
        reward_fn=_PlainTeamReward(),
    )  # fmt: skip
    np.testing.assert_array_equal(fused.reset(), plain.reset())
    rng = np.random.default_rng(1)
    for _ in range(60):
        act = rng.uniform(-1, 1, (fused.num_envs, 1)).astype(np.float32)
        f, p = fused.step(act), plain.step(act)
        for x, y in zip(f[:3], p[:3], strict=True):
            np.testing.assert_array_equal(x, y)
        for i, j in zip(f[3], p[3], strict=True):
            assert i.keys() == j.keys()
            for key in i:
                np.testing.assert_array_equal(i[key], j[key], key)


class _PlainBody(UAVBodyFrameObservation):
    """The body-frame observation through the generic hook path."""


class _PlainShaped(ShapedUAVReward):
    """The shaped UAV reward through the generic hook path."""


RECIPE_WEIGHTS = {"w_near_miss": 5.0, "near_miss_radius": 0.12, "w_proximity": 2.0}
SHAPED_ALL = {"w_rate": 0.5, "w_on_orbit": 0.3, "radius_clip": 0.4, "w_proximity": 2.0}


@pytest.mark.parametrize(
    ("overrides", "learners", "weights"),
    [
        ({}, ("uav",), RECIPE_WEIGHTS),
        ({"uav_lost": 1, "uav_lost_step": 30}, ("ugv", "uav"), SHAPED_ALL),
    ],
)  # fmt: skip
@pytest.mark.slow
def test_fused_body_frame_and_shaped_reward_equal_the_generic_hook_path(
    overrides, learners, weights
):
    """The recipe's hooks (``"uav_body"``, ``"uav_shaped"``) run in the fused pass; a step's
    outputs must be bit for bit those of the same hooks called on the World."""
    cfg = ReconConfig.paper(episode_steps=80, **overrides)
    fused = ReconParallelEnv(
        cfg, learners=learners, observation_fn="uav_body",
        reward_fn=TeamReward(uav=ShapedUAVReward(**weights)),
    )  # fmt: skip
    plain = ReconParallelEnv(
        cfg, learners=learners, observation_fn=_PlainBody(),
        reward_fn=TeamReward(uav=_PlainShaped(**weights)),
    )  # fmt: skip
    f = fused._team._flags
    assert fused._team._fused and f[kn.O.uav_body] and f[kn.O.uav_shaped]
    assert not plain._team._flags[kn.O.uav_body] and not plain._team._flags[kn.O.uav_shaped]
    _assert_same_episodes(fused, plain, seed=5, action_seed=2)


def test_fused_recipe_vec_env_equals_the_generic_hook_path():
    from recon_env.envs.sb3 import make_vec_env

    cfg = ReconConfig.paper(episode_steps=40)
    make = lambda obs, rew: make_vec_env(  # noqa: E731
        "uav", n_envs=40, config=cfg, info_metrics=True, observation_fn=obs,
        reward_fn=TeamReward(uav=rew(**RECIPE_WEIGHTS)),
    )  # fmt: skip
    fused, plain = make("uav_body", ShapedUAVReward), make(_PlainBody(), _PlainShaped)
    assert fused.team._flags[kn.O.uav_body] and fused.team._flags[kn.O.uav_shaped]
    np.testing.assert_array_equal(fused.reset(), plain.reset())
    rng = np.random.default_rng(3)
    for _ in range(50):
        act = rng.uniform(-1, 1, (fused.num_envs, 1)).astype(np.float32)
        for x, y in zip(fused.step(act)[:3], plain.step(act)[:3], strict=True):
            np.testing.assert_array_equal(x, y)


def _body_features_numpy(obs, cfg):
    """The former numpy formulation of the body-frame features (the reference)."""
    lay, J = uav_layout(cfg), max(cfg.n_uav - 1, 0)
    g = lambda name: obs[..., lay[name]]  # noqa: E731
    delta, prev, h, dc, d = g("delta"), g("delta_prev"), g("heading"), g("dc"), g("radius")[..., 0]
    eta = np.stack((-h[..., 1], h[..., 0]), axis=-1)

    def body(v):
        hh, ee = (h, eta) if v.ndim == h.ndim else (h[..., None, :], eta[..., None, :])
        return np.stack(((v * hh).sum(-1), (v * ee).sum(-1)), axis=-1)

    rho, rho_prev = np.sqrt((delta * delta).sum(-1)), np.sqrt((prev * prev).sum(-1))
    u = np.where((rho > 0)[..., None], -delta / np.where(rho > 0, rho, 1.0)[..., None], 0.0)
    step, err = cfg.V * cfg.T, rho - d
    own = np.concatenate(
        (err[..., None], np.tanh(err / 0.1)[..., None], d[..., None], body(u),
         ((rho - rho_prev) / step)[..., None], body(dc) / step), axis=-1,
    )  # fmt: skip
    mu, vel = (
        g("other_pos").reshape(*obs.shape[:-1], J, 2),
        g("other_vel").reshape(*obs.shape[:-1], J, 2),
    )
    mask = g("other_mask")[..., None]
    rel = np.where(mask > 0.5, (vel - cfg.V * h[..., None, :]) / cfg.V, 0.0)
    dist = np.sqrt((mu * mu).sum(-1, keepdims=True))
    slots = np.concatenate((body(mu), body(rel), dist, mask), axis=-1)
    return np.concatenate((own, slots.reshape(*obs.shape[:-1], -1)), axis=-1)


def test_compiled_body_features_and_shaped_reward_match_the_numpy_formulas():
    """The compiled rows against the former numpy formulas: within 1 ulp (math.tanh against
    np.tanh; every other entry is the same arithmetic), and the layout constants agree."""
    assert (len(UAV_BODY_FIELDS), SLOT_WIDTH) == (kn.UAV_BODY_OWN, kn.UAV_BODY_SLOT)
    assert (
        tuple(f.name for f in __import__("dataclasses").fields(ShapedUAVReward))
        == kn.SHAPED_REWARD_PARAMS
    )
    cfg = ReconConfig.paper(episode_steps=10**6)
    team = BatchedTeam(cfg, 16, learners=())
    team.reset([np.random.default_rng(b) for b in range(16)])
    for _ in range(40):
        team.step({})
    obs = team.world.uav_obs
    np.testing.assert_array_max_ulp(uav_body_features(obs, cfg), _body_features_numpy(obs, cfg), 1)
    w = ShapedUAVReward(**SHAPED_ALL)
    err, sep = np.abs(team.world.uav_radius_error()), team.world.uav_separation()
    lay = uav_layout(cfg)
    rate = np.abs(
        np.linalg.norm(obs[..., lay["delta"]], axis=-1)
        - np.linalg.norm(obs[..., lay["delta_prev"]], axis=-1)
    ) / (cfg.V * cfg.T)
    effort = np.abs(team.world.uav_omega) / cfg.omega_max
    ref = -(
        w.w_radius * np.minimum(err, w.radius_clip) + w.w_rate * rate
        + w.w_near_miss * (sep < w.near_miss_radius) + w.w_collision * (sep < w.collision_radius)
        + w.w_proximity * np.maximum(0.0, 1.0 - sep / w.proximity_radius) ** 2
        + w.w_effort * effort
    ) + w.w_on_orbit * (err < w.on_orbit_tolerance)  # fmt: skip
    np.testing.assert_array_equal(w(team.world)["uav"], ref)


def test_custom_observation_hook_of_the_wrong_width_is_a_clear_error():
    class Narrow(OnBoardObservation):
        def __call__(self, world):
            obs = super().__call__(world)
            return {"ugv": obs["ugv"][..., :-1], "uav": obs["uav"]}

    env = ReconParallelEnv(observation_fn=Narrow(), learners=("ugv",))
    with pytest.raises(ValueError, match=r"observation_fn returned shape .* for ugv"):
        env.reset(seed=0)


def _imported_modules(path):
    import ast

    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module


@pytest.mark.slow
def test_recon_env_never_imports_the_layers_built_on_it():
    """``baselines`` and ``training`` build on ``recon_env``: no import runs back
    up, at module level or inside a function."""
    from pathlib import Path

    import recon_env

    root = Path(recon_env.__file__).parent
    offenders = {
        f"{path.relative_to(root.parent)}: {name}"
        for path in sorted(root.rglob("*.py"))
        for name in _imported_modules(path)
        if name.split(".")[0] in ("baselines", "training")
    }
    assert not offenders, sorted(offenders)


@pytest.mark.slow
def test_read_only_install_imports_and_steps(tmp_path):
    """A read-only copy of the package, with HOME and XDG_CACHE_HOME not
    writable, imports (compiling its kernels into a temporary directory) and steps.

    Besides the permission bits (which root ignores), every cache candidate but the temporary
    directory is made impossible to create for any user: a file where the directory would be.
    """
    import os
    import shutil
    import stat
    from pathlib import Path

    import recon_env

    site = tmp_path / "site"
    shutil.copytree(
        Path(recon_env.__file__).parent, site / "recon_env",
        ignore=shutil.ignore_patterns("__pycache__"),
    )  # fmt: skip
    (site / "recon_env" / "sim" / "kernels" / "__pycache__").write_text("")
    home = tmp_path / "home"
    home.mkdir()
    (home / ".cache").write_text("")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    read_only = stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP
    paths = [*site.rglob("*"), site, home]
    for path in paths:
        path.chmod(read_only if path.is_dir() else stat.S_IRUSR | stat.S_IRGRP)
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(
        HOME=str(home), XDG_CACHE_HOME=str(home / ".cache"), TMPDIR=str(tmp),
        PYTHONPATH=str(site), PYTHONDONTWRITEBYTECODE="1",
    )  # fmt: skip
    code = (
        "import numpy as np, recon_env\n"
        "from recon_env.sim import kernels as kn\n"
        "env = recon_env.ReconParallelEnv(episode_steps=50)\n"
        "env.reset(seed=0)\n"
        "for _ in range(3):\n"
        "    _, rew, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})\n"
        "assert all(np.isfinite(r) for r in rew.values())\n"
        "print(recon_env.__file__, kn.CACHE_DIR, sep='\\n')\n"
    )
    try:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=tmp,
            timeout=600,
        )  # fmt: skip
    finally:
        for path in paths:
            path.chmod(stat.S_IRWXU)
    assert out.returncode == 0, out.stderr[-3000:]
    module, cache = out.stdout.split()
    assert Path(module).is_relative_to(site)
    assert Path(cache).is_relative_to(tmp) and any(Path(cache).iterdir())


def test_equation_table_names_functions_and_tests_that_exist():
    """recon_env.sim.equation_table.EQUATIONS (rendered into the docs): every kernel and wrapper
    resolves, every test node id names a test function of its file, every label of the
    model (M1-M14, M16) and of docs/faults.md (F1-F6) is listed once."""
    import ast
    from pathlib import Path

    from recon_env.sim.equation_table import EQUATIONS, Equation, resolve

    root = Path(__file__).resolve().parent.parent
    labels = [eq.label for eq in EQUATIONS]
    assert len(set(labels)) == len(labels)
    expected = {f"M{i}" for i in range(1, 17) if i != 15} | {f"F{i}" for i in range(1, 7)}
    assert expected <= set(labels)
    tests: dict[str, set[str]] = {}
    for eq in EQUATIONS:
        assert isinstance(eq, Equation) and eq.title and eq.tests
        kernel = resolve(eq.kernel)
        assert isinstance(kernel, (kn.Kernel, numba.core.registry.CPUDispatcher)), eq.kernel
        # every labelled equation, the faults included, is a named scalar function
        assert eq.kernel.startswith("recon_env.sim.kernels.equations."), eq.label
        if eq.wrapper is not None:
            assert callable(resolve(eq.wrapper)) or isinstance(resolve(eq.wrapper), property)
        for node in eq.tests:
            path, _, name = node.partition("::")
            if path not in tests:
                tree = ast.parse((root / path).read_text(encoding="utf-8"))
                tests[path] = {f.name for f in tree.body if isinstance(f, ast.FunctionDef)}
            assert name in tests[path], node


@pytest.mark.slow
def test_named_equations_hand_cases():
    """M1, M2, M3 (switchable), M8, M9 and the UGV plant as the kernels call them."""
    order = np.array([2, 0, 1], dtype=np.int64)
    assert [kn.tdma_sender(k, order) for k in range(7)] == [2, 0, 1, 2, 0, 1, 2]
    assert kn.age1(np.int64(9), np.int64(4)) == 5
    tau_t = 3 * 0.1  # M3: x + (tau T) u
    assert kn.compensate2(1.0, -2.0, 0.5, 4.0, 3, 0.1, True) == (
        1.0 + tau_t * 0.5,
        -2.0 + tau_t * 4.0,
    )
    # off: the raw entry, bit for bit (a -0.0 stays -0.0: no "+ 0 * u")
    x, y = kn.compensate2(-0.0, 2.0, np.inf, 1.0, 3, 0.1, False)
    assert (np.signbit(x), y) == (True, 2.0)
    assert kn.centroid_step1(3.0, 6.0, 2, 1.0, -1.0, 0.5) == (1.5, 1.5)
    assert kn.ugv_plant1(1.0, 2.0, 3.0, 4.0, 10.0, -10.0, 0.5) == (2.5, 4.0, 8.0, -1.0)
    # M9 over 3 UGVs at k = 5, entries stamped 5, 4, 0; T = 0.1
    tcen = np.array([[[1.0, 0.0], [2.0, 0.0], [3.0, 3.0]]])
    tvel = np.array([[[0.0, 0.0], [10.0, 0.0], [0.0, -1.0]]])
    stamp = np.array([[5, 4, 0]], dtype=np.int64)
    k = np.int64(5)
    tab = kn.UAVTables(tvel, tcen, stamp)  # the UAVs' table, fields by name
    # compensated: (1, 0), (2 + 1 * .1 * 10, 0) = (3, 0), (3, 3 - 5 * .1) = (3, 2.5)
    assert kn.uav_centroid(0, k, tab, 0.1, True, False, 0) == (7 / 3, 2.5 / 3)
    assert kn.uav_centroid(0, k, tab, 0.1, False, False, 0) == (2.0, 1.0)
    # F5 with horizon 1: the entry of age 5 is left out; horizon -1: none is fresh, all count
    assert kn.uav_centroid(0, k, tab, 0.1, False, True, 1) == (1.5, 0.0)
    assert kn.uav_centroid(0, k, tab, 0.1, False, True, -1) == (2.0, 1.0)


def test_fault_equations_hand_cases():
    """F3-F6 as the kernels call them: the jammed slot, the UGV failure and UAV loss from step
    f on (k < f still works), the F5 horizon (an entry exactly T_f old stays in force)."""
    assert kn.jammed1(np.int64(2), np.int64(2)) and not kn.jammed1(np.int64(1), np.int64(2))
    assert not kn.jammed1(np.int64(0), np.int64(-1))  # -1: no jammed slot, UGV 0 included
    for alive1 in (kn.ugv_alive1, kn.uav_alive1):
        assert alive1(np.int64(6), np.int64(7)) and not alive1(np.int64(7), np.int64(7))
        assert alive1(np.int64(10**6), np.int64(np.iinfo(np.int64).max))  # never drawn
    assert kn.in_force1(np.int64(6), np.int64(6)) and not kn.in_force1(np.int64(7), np.int64(6))
    assert not kn.in_force1(np.int64(0), np.int64(-1))
