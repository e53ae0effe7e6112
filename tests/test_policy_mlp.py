"""The policy network's forward (recon_env.sim.kernels.mlp): a fixed order of arithmetic, so the
same bits on every CPU, for every batch shape, under any of numpy's dispatch settings."""

from __future__ import annotations

import itertools
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from recon_env.sim.kernels import mlp
from recon_env.sim.kernels.mlp import dense, mlp_forward, tanh1

ROOT = Path(__file__).resolve().parents[1]


def _net(rng, sizes, dtype=np.float32):
    return [
        ((rng.normal(size=(o, i)) / np.sqrt(i)).astype(dtype), rng.normal(size=o).astype(dtype))
        for i, o in itertools.pairwise(sizes)
    ]


def _reference(x, layers, activation, output):
    """The same arithmetic in plain numpy elementwise operations (no matmul, no FMA): float64
    products summed over k in increasing order, the bias, one rounding per layer, tanh1."""
    act = {"tanh": np.vectorize(tanh1), "relu": lambda v: np.where(v < 0, 0.0, v)}
    out = {"tanh": np.vectorize(tanh1), "clip": lambda v: np.clip(v, -1.0, 1.0)}
    h = x
    for n, (w, b) in enumerate(layers):
        acc = np.zeros((h.shape[0], w.shape[0]))
        for k in range(w.shape[1]):
            acc = acc + h[:, k : k + 1].astype(np.float64) * w[:, k].astype(np.float64)
        z = (acc + b.astype(np.float64)).astype(w.dtype).astype(np.float64)
        f = out[output] if n == len(layers) - 1 else act[activation]
        h = f(z).astype(w.dtype)
    return h


@pytest.mark.parametrize(
    "activation,output", [("tanh", "clip"), ("tanh", "tanh"), ("relu", "clip")]
)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_forward_is_the_fixed_order_reference_bit_for_bit(activation, output, dtype):
    rng = np.random.default_rng(1)
    layers = _net(rng, [13, 64, 64, 2], dtype)
    x = (3 * rng.normal(size=(37, 13))).astype(dtype)
    got = mlp_forward(x, layers, activation, output)
    assert got.dtype == dtype and got.shape == (37, 2)
    assert np.array_equal(got, _reference(x, layers, activation, output))
    # and it is the network numpy computes, to rounding
    h = x.astype(np.float64)
    for w, b in layers[:-1]:
        h = h @ w.T.astype(np.float64) + b
        h = np.tanh(h) if activation == "tanh" else np.maximum(h, 0)
    y = h @ layers[-1][0].T.astype(np.float64) + layers[-1][1]
    y = np.tanh(y) if output == "tanh" else np.clip(y, -1, 1)
    np.testing.assert_allclose(got, y, atol=2e-6 if dtype == np.float32 else 1e-13)


def test_every_row_gets_the_same_bits_whatever_the_batch():
    rng = np.random.default_rng(2)
    layers = _net(rng, [30, 64, 64, 1])
    obs = rng.normal(size=(2, 4, 30)).astype(np.float32)
    full = mlp_forward(obs, layers, "tanh", "clip")
    assert full.shape == (2, 4, 1)
    flat = mlp_forward(obs.reshape(8, 30), layers, "tanh", "clip")
    assert np.array_equal(full.reshape(8, 1), flat)
    for i in range(8):  # one row alone, 1-D and 2-D, and inside other batches
        assert np.array_equal(mlp_forward(obs.reshape(8, 30)[i], layers, "tanh", "clip"), flat[i])
        assert np.array_equal(
            mlp_forward(obs.reshape(8, 30)[i : i + 1], layers, "tanh", "clip"), flat[i : i + 1]
        )
    big = np.concatenate([rng.normal(size=(93, 30)).astype(np.float32), obs.reshape(8, 30)])
    assert np.array_equal(mlp_forward(big, layers, "tanh", "clip")[93:], flat)
    strided = np.asfortranarray(obs.reshape(8, 30))  # any memory layout
    assert np.array_equal(mlp_forward(strided, layers, "tanh", "clip"), flat)
    assert mlp_forward(np.zeros((0, 30), np.float32), layers, "tanh", "clip").shape == (0, 1)


def test_tanh1_is_accurate_odd_and_saturates():
    xs = np.concatenate(
        [np.linspace(-25, 25, 20001), np.geomspace(1e-300, 30, 3000), [5e-324, 19.5, 19.49999]]
    )
    for x in xs:
        t, ref = tanh1(x), math.tanh(x)
        assert abs(t - ref) <= 3 * math.ulp(ref), x  # within 3 float64 ulp (measured: 3)
        assert tanh1(-x) == -t
    assert math.copysign(1.0, tanh1(-0.0)) == -1.0 and math.copysign(1.0, tanh1(0.0)) == 1.0
    assert tanh1(1e308) == 1.0 and tanh1(-np.inf) == -1.0 and math.isnan(tanh1(np.nan))
    # float32: the correctly rounded tanh of the float32 input for all but a rare tie
    x32 = np.float32(xs)
    got = np.array([tanh1(float(v)) for v in x32]).astype(np.float32)
    ref = np.tanh(x32.astype(np.float64)).astype(np.float32)
    assert np.mean(got == ref) > 0.999
    assert np.all(np.abs(got - ref) <= np.spacing(np.abs(ref)))


def test_activations_clip_relu_and_pass_nan_as_numpy():
    w = np.eye(3, dtype=np.float32)
    b = np.array([0.0, 0.0, 0.25], np.float32)
    x = np.array([[-2.0, 3.0, 0.5]], np.float32)
    assert np.array_equal(mlp_forward(x, [(w, b)], "tanh", "clip"), [[-1, 1, 0.75]])
    y = mlp_forward(x, [(w, b), (w, -b)], "relu", "tanh")
    assert (
        y[0, 0] == 0.0
        and y[0, 1] == np.float32(np.tanh(3.0))
        and y[0, 2] == np.float32(np.tanh(0.5))
    )
    nan = np.array([[np.nan, 1.0, 0.0]], np.float32)  # NaN * 0 is NaN: every output, as x @ w.T
    assert np.isnan(mlp_forward(nan, [(w, b), (w, b)], "relu", "tanh")).all()
    assert np.isnan(mlp_forward(nan, [(w, b)], "tanh", "clip")).all()


def test_layer_dtypes_follow_numpy_promotion():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(5, 4))
    l32, l64 = _net(rng, [4, 8], np.float32), _net(rng, [8, 2], np.float64)
    assert mlp_forward(x, l32 + l64, "tanh", "clip").dtype == np.float64
    assert mlp_forward(x, _net(rng, [4, 8, 2], np.float16), "tanh", "clip").dtype == np.float16
    assert mlp_forward(x, l32 + _net(rng, [8, 2], np.float32), "tanh", "clip").dtype == np.float32


def test_bad_arguments_name_what_is_wrong():
    layers = _net(np.random.default_rng(4), [4, 8, 2])
    x = np.zeros((3, 4), np.float32)
    with pytest.raises(ValueError, match="activation must be one of"):
        mlp_forward(x, layers, "sigmoid", "clip")
    with pytest.raises(ValueError, match="output must be one of"):
        mlp_forward(x, layers, "tanh", "")
    with pytest.raises(ValueError, match="layer 0 has 4 inputs, got 5"):
        mlp_forward(np.zeros((3, 5), np.float32), layers, "tanh", "clip")
    with pytest.raises(ValueError, match="last axis"):
        mlp_forward(np.float32(1.0), layers, "tanh", "clip")


_CHILD = """
import json, re
import numpy as np
from recon_env.sim.kernels.mlp import dense, mlp_forward, tanh1
rng = np.random.default_rng(6)
sizes = [30, 64, 64, 2]
layers = [
    (rng.normal(size=(o, i)).astype(np.float32) / 5, rng.normal(size=o).astype(np.float32))
    for i, o in zip(sizes[:-1], sizes[1:])
]
x = (3 * rng.normal(size=(80, 30))).astype(np.float32)
y = mlp_forward(x, layers, "tanh", "tanh")
y64 = mlp_forward(x, [(w.astype(float), b.astype(float)) for w, b in layers], "relu", "tanh")
code = [*dense.inspect_asm().values(), *tanh1.inspect_asm().values()]
ir = [*dense.inspect_llvm().values(), *tanh1.inspect_llvm().values()]
print(json.dumps({
    "y": y.tobytes().hex(), "y64": y64.tobytes().hex(),
    "numpy_tanh": np.tanh(x / 3).tobytes().hex(),
    "signatures": len(dense.signatures), "asm_chars": sum(map(len, code)),
    "ymm": any("ymm" in a for a in code), "mulpd": any("mulpd" in a for a in code),
    "fma": [m for a in code for m in re.findall(r"\\bv?f(?:n)?m(?:add|sub)[0-9a-z]*\\b", a)],
    "fast": [m for a in ir
             for m in re.findall(r"\\bf(?:add|sub|mul|div) (?:fast|contract|reassoc)", a)],
    "fma_calls": [a.count("llvm.fma") + a.count("fmuladd") for a in ir],
}))
"""


def _host_has(feature):
    from numpy._core._multiarray_umath import __cpu_features__

    return bool(__cpu_features__.get(feature))


def _child(tmp, extra=None):
    """_CHILD in a subprocess compiling into the fresh cache ``tmp`` (numba does not inspect
    cached code), with ``extra`` variables in its environment only."""
    env = {**os.environ, **(extra or {}), "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(tmp)}
    out = subprocess.run(
        [sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, cwd=ROOT
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def host_build(tmp_path_factory):
    return _child(tmp_path_factory.mktemp("numba-host"))


@pytest.mark.slow
def test_the_compiled_kernel_has_no_fused_multiply_add_nor_fast_math(host_build):
    r = host_build
    assert r["signatures"] == 2 and r["asm_chars"] > 1000  # compiled here, not read back
    assert r["mulpd"]  # vectorized (packed float64 multiplies) ...
    assert r["fma"] == [] and r["fast"] == [] and not any(r["fma_calls"])  # ... never fused
    assert dense.targetoptions.get("fastmath") in (None, False)
    assert tanh1.targetoptions.get("fastmath") in (None, False)


@pytest.mark.slow
def test_the_forward_in_this_process_is_the_fresh_build(host_build):
    rng = np.random.default_rng(6)  # the child's network and inputs
    layers = [
        (rng.normal(size=(o, i)).astype(np.float32) / 5, rng.normal(size=o).astype(np.float32))
        for i, o in itertools.pairwise([30, 64, 64, 2])
    ]
    x = (3 * rng.normal(size=(80, 30))).astype(np.float32)
    assert mlp_forward(x, layers, "tanh", "tanh").tobytes().hex() == host_build["y"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "env",
    [
        {"NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4 AVX512_ICL AVX512_SPR"},
        {"NUMBA_CPU_NAME": "generic"},  # numba compiles for SSE2 only: other vector widths
    ],
    ids=["numpy-dispatch-down", "numba-generic-x86-64"],
)
def test_forward_bits_do_not_depend_on_the_dispatch(env, host_build, tmp_path):
    """The same bits in a subprocess with numpy's AVX2/AVX-512 targets disabled, or with
    numba compiling for a generic x86-64 CPU, as in a subprocess without the setting; the
    setting is set in the subprocess's environment only. It does change numpy's tanh or the
    kernel's instructions there (else the comparison would prove nothing)."""
    other = _child(tmp_path, env)
    assert (other["y"], other["y64"]) == (host_build["y"], host_build["y64"])
    assert other["fma"] == [] and other["fast"] == []
    if "NUMBA_CPU_NAME" in env:
        assert not other["ymm"] and (host_build["ymm"] or not _host_has("AVX"))
    elif _host_has("X86_V3"):
        assert other["numpy_tanh"] != host_build["numpy_tanh"]


def test_a_shipped_policy_acts_through_this_kernel():
    from recon_env.policies.policy_file import load_policy

    folder = ROOT / "baselines" / "pretrained" / "uav-latency1"
    p = load_policy(folder, normalize_actions=True)
    x = np.random.default_rng(7).normal(size=(12, p.obs_dim)).astype(np.float32)
    assert np.array_equal(p.forward(x), mlp_forward(x, p.layers, p.activation, p.output))
    assert mlp.OUTPUT_CODES[p.output] in (mlp.ACT_CLIP, mlp.ACT_TANH)
