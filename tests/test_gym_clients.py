"""The Gymnasium views through real clients: Gymnasium 1.x's own idioms (the ``module:id``
form, ``gymnasium.register_envs``) and TorchRL's ``GymEnv`` by id."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from recon_env.envs.gym_envs import ENV_IDS


def _fresh(code: str) -> subprocess.CompletedProcess:
    """``code`` in a fresh interpreter (no ``import recon_env`` beforehand)."""
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False
    )


@pytest.mark.slow
def test_module_prefixed_id_needs_no_import_and_register_envs_is_a_no_op():
    """``gymnasium.make("recon_env:recon_env/UAVOrbit-v0")`` imports the package itself; the
    plain id without the import is Gymnasium's NamespaceNotFound (the message the docs
    quote), and ``gymnasium.register_envs(recon_env)`` makes it work."""
    code = (
        "import gymnasium as gym\n"
        "try:\n"
        "    gym.make('recon_env/UAVOrbit-v0')\n"
        "except gym.error.NamespaceNotFound as e:\n"
        "    print('NOTFOUND', e)\n"
        "env = gym.make('recon_env:recon_env/UAVOrbit-v0', episode_steps=5)\n"
        "obs, _ = env.reset(seed=0)\n"
        "print('SHAPE', obs.shape)\n"
        "import recon_env\n"
        "gym.register_envs(recon_env)\n"
        "print('IDS', sorted(k for k in gym.registry if k.startswith('recon_env/')))\n"
    )
    out = _fresh(code)
    assert out.returncode == 0, out.stderr
    assert "NOTFOUND Namespace recon_env not found" in out.stdout
    assert "SHAPE (" in out.stdout
    assert f"IDS {sorted(ENV_IDS)}" in out.stdout


@pytest.mark.parametrize("env_id", ["recon_env/UAVOrbit-v0", "recon_env/UGVTeam-v0"])
def test_torchrl_gymenv_by_id_constructs_and_rolls_out(env_id):
    """TorchRL passes ``frameskip``; the view refuses it in Python's wording, and TorchRL
    then repeats actions itself (``frame_skip``)."""
    pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv

    env = GymEnv(env_id, episode_steps=20)
    assert env.wrapper_frame_skip == 1
    td = env.rollout(5)
    assert td.batch_size == (5,)
    obs = td["observation"].numpy()
    assert np.isfinite(obs).all() and not np.array_equal(obs[0], obs[-1])
    assert td["next", "reward"].shape == (5, 1)
    # the same episode as Gymnasium's own, seed for seed, action for action
    import gymnasium

    ref = gymnasium.make(env_id, episode_steps=20)
    env.set_seed(7)  # TorchRL seeds with reset(seed=7); its next reset continues the generator
    o = env.reset()["observation"].numpy()
    ref.reset(seed=7)
    np.testing.assert_array_equal(o, ref.reset()[0])
    # TorchRL's frame skip: 4 steps of the same action per TorchRL step
    skip = GymEnv(env_id, episode_steps=20, frame_skip=4)
    assert skip.wrapper_frame_skip == 4
    assert skip.rollout(5, break_when_any_done=True)["next", "observation"].shape[0] == 5
