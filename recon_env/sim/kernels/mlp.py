"""The network of a policy file (:class:`recon_env.policies.policy_file.MLPPolicy`), in a fixed
order of arithmetic: the same bits on every x86-64 CPU.

Why not numpy: ``x @ w.T`` is a BLAS call, and numpy's bundled OpenBLAS chooses its kernel per
CPU at run time (Haswell, SkylakeX, Zen, ...), and per shape; each sums the products in its own
order, with or without fused multiply-adds, so the last bits of a float32 layer differ from one
machine to the next (and between a (2, n, D) and a (2n, D) batch). ``np.tanh`` is
SIMD-dispatched too (AVX2 and AVX-512 implementations of its own). A closed loop of 3000 steps
amplifies those bits into millimetres of a recorded evaluation. Here:

- :func:`dense` computes each output as ``sum_k x[i, k] * w[j, k]`` with k in increasing order,
  in float64 (the product of two float32 is exact in float64), then adds the bias and rounds
  once to the layer's dtype. Every row is computed alone, whatever the batch. The loop over
  outputs j is the inner one, so LLVM vectorizes it across outputs: each lane runs the same
  scalar IEEE operations in the same order, so the vector width (SSE2, AVX2, AVX-512) does not
  change a bit. No ``fastmath`` (no reassociation) and no contraction into fused
  multiply-adds (numba emits separate ``fmul``/``fadd`` without LLVM's ``contract`` flag: the
  compiled kernel holds no ``vfmadd``, which ``tests/test_policy_mlp.py`` checks).
- :func:`tanh1` is tanh from IEEE additions, multiplications and divisions only (no libm, whose
  glibc variants are chosen per CPU too, and no numpy ufunc): ``expm1`` by range reduction and
  a Taylor polynomial, ``tanh(a) = expm1(2a) / (expm1(2a) + 2)``; within 3 ulp of float64 tanh,
  so a float32 layer's activation is within an ulp of ``np.tanh`` in float32.

float32 and float64 layers compute in their dtype (accumulating in float64); another float
dtype (float16) computes in float64 and is rounded to it after each layer.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from recon_env.sim.kernels.compile import jit

#: what follows a layer: nothing, tanh, relu, a clip to [-1, 1]
ACT_NONE, ACT_TANH, ACT_RELU, ACT_CLIP = 0, 1, 2, 3
#: the policy file's "activation" (hidden layers) and "output" (the last one) -> the code
ACTIVATION_CODES = {"tanh": ACT_TANH, "relu": ACT_RELU}
OUTPUT_CODES = {"tanh": ACT_TANH, "clip": ACT_CLIP}

# ln 2 split so that k * _LN2_HI is exact for |k| < 2**20 (fdlibm's constants)
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
#: 1 / n! for n = 17 down to 2: the Taylor polynomial of expm1 after its first term, for the
#: reduced 0 <= r < ln 2 (r^16 / 17! < 8e-18)
_EXPM1_TAYLOR = np.array([1.0 / math.factorial(n) for n in range(17, 1, -1)])
#: tanh(a) for a >= this is 1.0 in float64 (1 - tanh(a) ~ 2 exp(-2a) < 2^-54); the formula
#: gives it there too, so larger arguments are clamped to it (2^k stays exact)
_TANH_ONE = 19.5


@jit
def tanh1(x):
    """tanh of a float64 from IEEE additions, multiplications and divisions (module doc).

    ``y = 2|x| = k ln 2 + r`` with ``k = floor(y / ln 2)`` and ``0 <= r < ln 2``, ``expm1(r)``
    by its Taylor polynomial, ``expm1(y) = 2^k expm1(r) + (2^k - 1)`` (no cancellation: both
    terms are >= 0), ``tanh = expm1(y) / (expm1(y) + 2)`` with the sign of x. Written without
    branches, so that LLVM can vectorize the loop that calls it (every lane runs the same
    operations: the same bits as one at a time)."""
    a = abs(x)
    a = a if a <= _TANH_ONE else _TANH_ONE  # NaN too: its result is chosen below
    y = a + a  # exact
    k = int(y * _INV_LN2)  # 0 <= k <= 56
    r = (y - k * _LN2_HI) - k * _LN2_LO
    p = 0.0
    for c in _EXPM1_TAYLOR:
        p = c + r * p
    em_r = r + (r * r) * p
    s = float(1 << k)  # 2^k, exact
    em = s * em_r + (s - 1.0)
    t = math.copysign(em / (em + 2.0), x)  # odd, and tanh(-0.0) = -0.0
    return x if x != x else t


@jit
def dense(x, wt, b, act, out):
    """``out[i] = act(x[i] @ wt + b)`` for every row i of x (R, K), with wt (K, J) the
    transposed weight, b (J,) and out (R, J) of x's dtype (float32 or float64); products and
    sums in float64, k in increasing order, rounded once to out's dtype before ``act``
    (:data:`ACT_NONE`, :data:`ACT_TANH`, :data:`ACT_RELU` or :data:`ACT_CLIP`)."""
    R, K = x.shape
    J = wt.shape[1]
    acc = np.empty(J, dtype=np.float64)
    for i in range(R):
        for j in range(J):
            acc[j] = 0.0
        for k in range(K):
            xk = np.float64(x[i, k])
            for j in range(J):
                acc[j] += xk * np.float64(wt[k, j])
        for j in range(J):
            out[i, j] = acc[j] + np.float64(b[j])  # the layer's value, rounded to its dtype
        if act == ACT_TANH:
            for j in range(J):
                out[i, j] = tanh1(np.float64(out[i, j]))
        elif act == ACT_RELU:
            for j in range(J):
                v = np.float64(out[i, j])
                out[i, j] = 0.0 if v < 0.0 else v  # NaN passes, as through np.maximum
        elif act == ACT_CLIP:
            for j in range(J):
                v = np.float64(out[i, j])
                out[i, j] = -1.0 if v < -1.0 else (1.0 if v > 1.0 else v)
    return out


def _kernel_dtype(dtype: np.dtype) -> np.dtype:
    return dtype if dtype in (np.float32, np.float64) else np.dtype(np.float64)


def _dense_layer(h: np.ndarray, w: Any, b: Any, code: int) -> np.ndarray:
    """One layer of the fixed-order forward: ``dense`` (the kernel above) on (S, I) rows in
    the kernel's dtype, the result in the inputs' common dtype."""
    dtype = np.result_type(h, w, b)
    kd = _kernel_dtype(dtype)
    out = np.empty((h.shape[0], w.shape[0]), dtype=kd)
    dense(
        np.ascontiguousarray(h, dtype=kd),
        np.ascontiguousarray(np.asarray(w).T, dtype=kd),
        np.ascontiguousarray(b, dtype=kd),
        code,
        out,
    )
    return out if kd == dtype else out.astype(dtype)


def mlp_forward(
    x: np.ndarray,
    layers: Sequence[tuple[np.ndarray, np.ndarray]],
    activation: str,
    output: str,
) -> np.ndarray:
    """The network on inputs (..., in): each hidden layer ``activation`` ("tanh" or "relu")
    of ``x @ W.T + b``, the last one mapped by ``output`` ("tanh" or "clip" to [-1, 1]);
    (..., out) in the layers' dtype (the dtype numpy's ``x @ w.T + b`` would give: the input
    is taken in the first weight's dtype). The same bits on every CPU (module doc)."""
    if activation not in ACTIVATION_CODES:
        raise ValueError(
            f"activation must be one of {sorted(ACTIVATION_CODES)}, got {activation!r}"
        )
    if output not in OUTPUT_CODES:
        raise ValueError(f"output must be one of {sorted(OUTPUT_CODES)}, got {output!r}")
    x = np.asarray(x, dtype=layers[0][0].dtype)
    if x.ndim == 0:
        raise ValueError(f"the input needs a last axis of width {layers[0][0].shape[1]}")
    lead = x.shape[:-1]
    h = x.reshape(-1, x.shape[-1])
    last = len(layers) - 1
    for n, (w, b) in enumerate(layers):
        if h.shape[1] != w.shape[1]:
            raise ValueError(f"layer {n} has {w.shape[1]} inputs, got {h.shape[1]}")
        code = OUTPUT_CODES[output] if n == last else ACTIVATION_CODES[activation]
        h = _dense_layer(h, w, b, code)
    return h.reshape(*lead, h.shape[1])


# ---------------------------------------------------------------------- set pooling
@jit
def masked_mean_pool(h, mask, out):
    """``out[r, j]`` = the mean of ``h[r, q, j]`` over the slots q with ``mask[r, q] > 0.5``
    (0 where no slot is), for h (R, K, J) and out (R, J) of h's dtype; mask (R, K) float64.

    Exactly invariant under any permutation of the slots: per output j the K values (a
    padded slot's as +0.0, whatever it holds, NaN included) are sorted and summed in float64
    in that order (adding +0.0 to a partial sum changes no bit), then divided by the count
    and rounded once to out's dtype. No fastmath, no contraction (module doc)."""
    R, K, J = h.shape
    buf = np.empty(K, dtype=np.float64)
    for r in range(R):
        count = 0
        for q in range(K):
            if mask[r, q] > 0.5:
                count += 1
        for j in range(J):
            for q in range(K):
                buf[q] = np.float64(h[r, q, j]) if mask[r, q] > 0.5 else 0.0
            srt = np.sort(buf)
            acc = 0.0
            for q in range(K):
                acc += srt[q]
            out[r, j] = acc / count if count > 0 else 0.0
    return out


def set_forward(
    x: np.ndarray,
    own_dim: int,
    slot_dim: int,
    slots: int,
    phi: Sequence[tuple[np.ndarray, np.ndarray]],
    rho: Sequence[tuple[np.ndarray, np.ndarray]],
    activation: str,
    output: str,
) -> np.ndarray:
    """A DeepSets network on flat set rows (..., A + K F + K) (``own | slots | mask``,
    :mod:`recon_env.task.set_observations`): each slot's F features through ``phi`` (every layer
    followed by ``activation``), the masked mean over the slots (:func:`masked_mean_pool`:
    exactly invariant under permutations of the slots; padded slots change nothing), then
    ``rho`` (an MLP, :func:`mlp_forward`, its last layer mapped by ``output``) on
    ``own | pooled``. The same determinism rules as :func:`mlp_forward`: every row alone, a
    fixed order of arithmetic, the same bits on every CPU; (..., out) in the layers' dtype."""
    if activation not in ACTIVATION_CODES:
        raise ValueError(
            f"activation must be one of {sorted(ACTIVATION_CODES)}, got {activation!r}"
        )
    if not phi or not rho:
        raise ValueError("a set network needs at least one phi layer and one rho layer")
    width = own_dim + slots * slot_dim + slots
    x = np.asarray(x, dtype=phi[0][0].dtype)
    if x.ndim == 0 or x.shape[-1] != width:
        raise ValueError(
            f"the input needs a last axis of width {width} (own {own_dim} + {slots} slots x "
            f"{slot_dim} + mask {slots}), got shape {x.shape}"
        )
    lead = x.shape[:-1]
    rows = x.reshape(-1, width)
    R = rows.shape[0]
    h = rows[:, own_dim : own_dim + slots * slot_dim].reshape(R * slots, slot_dim)
    code = ACTIVATION_CODES[activation]
    for n, (w, b) in enumerate(phi):
        if h.shape[1] != w.shape[1]:
            raise ValueError(f"phi layer {n} has {w.shape[1]} inputs, got {h.shape[1]}")
        h = _dense_layer(h, w, b, code)
    J = h.shape[1]
    kd = _kernel_dtype(h.dtype)
    pooled = np.empty((R, J), dtype=kd)
    mask = np.ascontiguousarray(rows[:, own_dim + slots * slot_dim :], dtype=np.float64)
    masked_mean_pool(np.ascontiguousarray(h.reshape(R, slots, J), dtype=kd), mask, pooled)
    pooled = pooled if kd == h.dtype else pooled.astype(h.dtype)
    z = np.concatenate((rows[:, :own_dim].astype(pooled.dtype), pooled), axis=1)
    y = mlp_forward(z, rho, activation, output)
    return y.reshape(*lead, y.shape[1])
