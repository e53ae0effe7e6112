"""Validation of a :class:`recon_env.ReconConfig`: the limits of its fields, the checks of
each value and of their combinations, in one function, :func:`checked_fields`, which
``ReconConfig.__post_init__`` calls (the one place a configuration is validated).

Every refusal is a :class:`ValueError` ``"ReconConfig.<field>: <reason>"``. The checks read
the fields from a mapping of their values (this module does not import the configuration);
the analyses behind the last checks (drawable initial conditions, loop stability) are the
functions of :mod:`recon_env.sim.feasibility`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NoReturn

import numpy as np

from recon_env.sim import feasibility as _feasibility
from recon_env.sim import graph as _graph
from recon_env.sim.consensus import OWN_STATES

GRAPHS = ("complete", "ring", "knearest", "matrix")
AVOIDANCE_TRIGGERS = ("cpa", "distance")

# Sane limits (documented in the ReconConfig docstring). Inside them every quantity the
# simulator computes stays finite in float64 and every observation finite in float32.
FLOAT_LIMIT = 1e15  # |x| of every real field and range end [SI units]
T_MIN = 1e-9  # smallest sampling period [s] (the M10 finite differences divide by T^2)
STATE_LIMIT = 1e30  # largest position / velocity bound over an episode (observations.bounds)
MAX_STEPS = 10**12  # episode_steps and every step-valued field
MAX_UGV = 10**6
MAX_ACTUATION_LATENCY = 64  # steps (the core keeps a (B, M, L) buffer of commands in flight)
MAX_UAV = 10**4
MAX_EXPECTED_DRAWS = 10_000  # whole-set redraws of the UGV positions accepted on average


def _fail(name: str, reason: str) -> NoReturn:
    raise ValueError(f"ReconConfig.{name}: {reason}")


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool | np.bool_):
        _fail(name, f"must be a real number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        _fail(name, f"must be a real number, got {value!r}")
    if not math.isfinite(v):
        _fail(name, f"must be finite, got {value!r}")
    if abs(v) > FLOAT_LIMIT:
        _fail(name, f"|{v:.6g}| exceeds the limit {FLOAT_LIMIT:.0e} of a real field")
    return v


def _bool(name: str, value: Any) -> bool:
    """Only bool and numpy bool: strings such as "false", numbers or NaN are refused."""
    if not isinstance(value, bool | np.bool_):
        _fail(name, f"must be a bool (True or False), got {value!r}")
    return bool(value)


def _positive(name: str, value: Any) -> float:
    v = _finite(name, value)
    if v <= 0.0:
        _fail(name, f"must be > 0, got {value!r}")
    return v


def _int(name: str, value: Any, limit: int = MAX_STEPS) -> int:
    """An int (Python or numpy, not bool) with |value| <= limit (so it fits int64)."""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        _fail(name, f"must be an int, got {value!r}")
    v = int(value)
    if abs(v) > limit:
        _fail(name, f"{v} exceeds the limit {limit:.0e}")
    return v


def _range(name: str, value: Any) -> tuple[float, float]:
    try:
        lo, hi = value
    except (TypeError, ValueError):
        _fail(name, f"must be a pair (low, high), got {value!r}")
    lo, hi = _finite(name, lo), _finite(name, hi)
    if not lo < hi:
        _fail(name, f"needs low < high, got ({lo}, {hi})")
    return (lo, hi)


def state_bounds(
    *,
    episode_steps: int,
    T: float,
    alpha_max: float,
    V: float,
    ugv_pos_range: tuple[float, float],
    ugv_vel_range: tuple[float, float],
    uav_pos_range: tuple[float, float],
) -> tuple[float, float, float]:
    """Worst-case (position [m], velocity [m/s], age [steps]) bounds over an episode for any
    admissible actions (``ReconConfig.state_bounds``; used by
    ``recon_env.task.observations.bounds``).

    |u| <= max|u(0)| + alpha_max T K per axis; a position moves at most K T max(|u|, V) from
    its initial range, and a difference of two positions is at most twice that.
    """
    K = episode_steps
    vel = max(abs(x) for x in ugv_vel_range) + alpha_max * T * K
    extent = max(abs(x) for x in (*ugv_pos_range, *uav_pos_range))
    pos = 2.0 * (extent + K * T * max(vel, V) * math.sqrt(2.0))
    return float(pos), float(vel), float(K)


def _bounds_of(v: Mapping[str, Any]) -> tuple[float, float, float]:
    return state_bounds(
        episode_steps=v["episode_steps"],
        T=v["T"],
        alpha_max=v["alpha_max"],
        V=v["V"],
        ugv_pos_range=v["ugv_pos_range"],
        ugv_vel_range=v["ugv_vel_range"],
        uav_pos_range=v["uav_pos_range"],
    )


PAPER_D = (0.2432, 0.4865, 0.7297, 0.9730)
#: the spacing of the paper's orbit radii: d_m = m x 0.97297 / 4 m, rounded to 0.1 mm
PAPER_D_SPACING = 0.97297 / 4
PAPER_N_UGV = 7  # the paper's team: 7 UGVs in ugv_pos_range (-1.7, 1.7), separation 0.2 m
PAPER_UGV_POS_RANGE = (-1.7, 1.7)
#: the least probability that one whole draw of the size-aware square succeeds
UGV_DRAW_FLOOR = 0.01


def uav_radii(n_uav: int) -> tuple[float, ...]:
    """The orbit radii of ``n_uav`` UAVs when only M is given: the paper's equally spaced
    radii continued, d_m = m x 0.97297 / 4 m (m = 1..M) rounded to 0.1 mm, so M = 4 gives
    :data:`PAPER_D` exactly, the innermost orbit (the one omega_max >= V / min(d) bounds) stays
    the paper's for every M and neighbouring orbits stay 0.243 m apart (docs/model.md, the
    size-aware defaults). ValueError naming ``n_uav`` for anything but an int in 0..1e4."""
    if isinstance(n_uav, bool) or not isinstance(n_uav, int | np.integer):
        raise ValueError(f"ReconConfig.n_uav: must be an int in 0..{MAX_UAV}, got {n_uav!r}")
    if not 0 <= int(n_uav) <= MAX_UAV:
        raise ValueError(f"ReconConfig.n_uav: must be in 0..{MAX_UAV}, got {n_uav!r}")
    return tuple(round(m * PAPER_D_SPACING, 4) for m in range(1, int(n_uav) + 1))


def ugv_pos_range_for(
    n_ugv: int,
    min_separation: float = 0.2,
    base: tuple[float, float] = PAPER_UGV_POS_RANGE,
    n_base: int = PAPER_N_UGV,
) -> tuple[float, float]:
    """The square of the initial UGV positions for ``n_ugv`` UGVs, scaled from ``base`` (the
    square of ``n_base`` UGVs; the paper's by default) so that the minimum separation stays
    drawable (docs/model.md, the size-aware defaults): ``base`` itself for n_ugv <= n_base;
    above, ``base`` widened about its centre to side_base sqrt(n_ugv / n_base) (the base
    team's density), or wider where needed so that one whole draw keeps every pair
    ``min_separation`` apart with probability >= :data:`UGV_DRAW_FLOOR` (0.01: at most 100
    expected redraws; :func:`recon_env.sim.feasibility.separation_draw_probability`), the smallest
    such side found by bisection to 1e-9 of the side. The paper's density holds up to N = 120
    (separation
    0.2 m); beyond, the side grows about as N. Ends are rounded outward to 1e-6 m. ValueError
    naming the argument for a bad one."""
    for name, v in (("n_ugv", n_ugv), ("n_base", n_base)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 2 <= v <= MAX_UGV:
            raise ValueError(f"ReconConfig.{name}: must be an int in 2..{MAX_UGV}, got {v!r}")
    if isinstance(min_separation, bool) or not isinstance(
        min_separation, int | float | np.integer | np.floating
    ):
        raise ValueError(f"ReconConfig.ugv_min_separation: a number, got {min_separation!r}")
    sep = float(min_separation)
    if not (math.isfinite(sep) and 0.0 <= sep <= FLOAT_LIMIT):
        raise ValueError(f"ReconConfig.ugv_min_separation: finite and >= 0, got {sep!r}")
    try:
        lo, hi = (float(x) for x in base)
    except (TypeError, ValueError):
        raise ValueError(f"ReconConfig.ugv_pos_range: a (low, high) pair, got {base!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"ReconConfig.ugv_pos_range: finite with low < high, got {base!r}")
    if n_ugv <= n_base:
        return (lo, hi)
    n = int(n_ugv)
    side = (hi - lo) * math.sqrt(n / n_base)
    if _feasibility.separation_draw_probability(n, sep, side) < UGV_DRAW_FLOOR:
        low, high = side, 2.0 * side
        while _feasibility.separation_draw_probability(n, sep, high) < UGV_DRAW_FLOOR:
            low, high = high, 2.0 * high
        while high - low > 1e-9 * high:
            mid = 0.5 * (low + high)
            if _feasibility.separation_draw_probability(n, sep, mid) >= UGV_DRAW_FLOOR:
                high = mid
            else:
                low = mid
        side = high
    centre = 0.5 * (lo + hi)
    return (math.floor((centre - side / 2) * 1e6) / 1e6, math.ceil((centre + side / 2) * 1e6) / 1e6)


def _size_aware_defaults(raw: dict[str, Any]) -> None:
    """Fill in the size-aware defaults (docs/model.md) before the checks: ``d`` from
    ``n_uav`` when M is given with the paper's radii of another count (which was refused
    before: no accepted configuration changes), and ``ugv_pos_range=None``, the square scaled
    with N (:func:`ugv_pos_range_for`)."""
    m = raw["n_uav"]
    if (
        m is not None
        and isinstance(m, int | np.integer)
        and not isinstance(m, bool)
        and 0 <= m <= MAX_UAV
        and m != len(PAPER_D)
        and isinstance(raw["d"], tuple | list)
        and tuple(raw["d"]) == PAPER_D
    ):
        raw["d"] = uav_radii(int(m))
    if raw["ugv_pos_range"] is None:
        n, sep = raw["n_ugv"], raw["ugv_min_separation"]
        if isinstance(n, int | np.integer) and not isinstance(n, bool) and n < 2:
            raise ValueError(f"ReconConfig.n_ugv: needs at least 2 UGVs, got {n}")
        raw["ugv_pos_range"] = ugv_pos_range_for(n, sep)


def checked_fields(values: Mapping[str, Any]) -> dict[str, Any]:
    """The fields of a configuration, checked and normalized (ints as int, reals as float,
    sequences as tuples, ``n_uav`` filled in); raises ``ValueError("ReconConfig.<field>:
    <reason>")`` at the first refusal. The checks run in the order of the fields (team,
    UGVs, UAVs, episode, faults), then the state bounds and the loop stability."""
    v = dict(values)
    _size_aware_defaults(v)  # d from n_uav alone; ugv_pos_range None: the size-aware square
    # --- team
    n = _int("n_ugv", v["n_ugv"], MAX_UGV)
    if n < 2:
        _fail("n_ugv", f"needs at least 2 UGVs, got {n}")
    v["n_ugv"] = n
    graph = v["graph"]
    if graph not in GRAPHS:
        _fail("graph", f"unknown graph {graph!r}; choose one of {GRAPHS}")
    v["knn_k"] = _int("knn_k", v["knn_k"], MAX_UGV)
    if graph == "knearest" and not 1 <= v["knn_k"] <= n - 1:
        _fail("knn_k", f"must be in 1..N-1 = 1..{n - 1}, got {v['knn_k']}")
    if graph == "matrix":
        v["adjacency"] = _adjacency(v["adjacency"], n)
    elif v["adjacency"] is not None:
        _fail("adjacency", f'is only used with graph="matrix", not graph={graph!r}')
    v["allow_disconnected"] = _bool("allow_disconnected", v["allow_disconnected"])
    v["allow_unstable"] = _bool("allow_unstable", v["allow_unstable"])
    # complete and ring graphs (N >= 2) are connected: no (N, N) matrix is built for them.
    if (
        graph == "matrix"
        and not v["allow_disconnected"]
        and not _graph.is_connected(np.asarray(v["adjacency"], dtype=bool))
    ):
        _fail(
            "adjacency",
            "the UGV graph is not connected, so velocity consensus is impossible "
            "(set allow_disconnected=True to accept it)",
        )
    v["tdma_order"] = _tdma_order(v["tdma_order"], n)
    v["delay_compensation"] = _bool("delay_compensation", v["delay_compensation"])
    if v["own_state"] not in OWN_STATES:
        _fail("own_state", f"unknown option {v['own_state']!r}; choose one of {OWN_STATES}")
    # --- UGVs
    v["T"] = _positive("T", v["T"])
    if v["T"] < T_MIN:
        _fail("T", f"{v['T']:.6g} s is below the smallest sampling period {T_MIN:.0e} s")
    a = _finite("a", v["a"])
    if a < 0:
        _fail("a", f"must be >= 0, got {v['a']!r}")
    v["a"] = a
    v["r_d"] = _positive("r_d", v["r_d"])
    v["kappa"] = _finite("kappa", v["kappa"])
    v["alpha_max"] = _positive("alpha_max", v["alpha_max"])
    # --- UAVs
    _check_uavs(v)
    # --- episode and initial conditions
    if _int("episode_steps", v["episode_steps"], MAX_STEPS) < 1:
        _fail("episode_steps", f"must be >= 1, got {v['episode_steps']}")
    v["episode_steps"] = int(v["episode_steps"])
    for name in ("ugv_pos_range", "ugv_vel_range", "uav_pos_range", "uav_heading_range"):
        v[name] = _range(name, v[name])
    sep = _finite("ugv_min_separation", v["ugv_min_separation"])
    if sep < 0:
        _fail("ugv_min_separation", f"must be >= 0, got {sep}")
    v["ugv_min_separation"] = sep
    _check_draws(v)
    # --- faults
    _check_faults(v)
    _check_bounds(v)
    if not v["allow_unstable"]:
        _check_stability(v)
    return v


def _adjacency(adjacency: Any, n: int) -> tuple[tuple[int, ...], ...]:
    if adjacency is None:
        _fail("adjacency", 'graph="matrix" needs an adjacency matrix')
    try:
        adj = np.asarray(adjacency)
    except (TypeError, ValueError):  # ragged rows
        _fail("adjacency", f"must be an N x N = {n} x {n} matrix of 0/1 (ragged rows?)")
    if adj.shape != (n, n):
        _fail("adjacency", f"must be N x N = {n} x {n}, got shape {adj.shape}")
    if adj.dtype.kind not in "biuf":
        _fail("adjacency", f"entries must be 0 or 1, got dtype {adj.dtype}")
    if not np.all((adj == 0) | (adj == 1)):
        _fail("adjacency", "entries must be 0 or 1")
    if np.any(np.diag(adj) != 0):
        _fail("adjacency", "must have a zero diagonal (no self loops)")
    if not np.array_equal(adj, adj.T):
        _fail("adjacency", "must be symmetric (the radio links are undirected)")
    return tuple(tuple(int(x) for x in row) for row in adj)


def _tdma_order(tdma_order: Any, n: int) -> str | tuple[int, ...]:
    if isinstance(tdma_order, str):
        if tdma_order != "ascending":
            _fail(
                "tdma_order",
                f'unknown order {tdma_order!r}; use "ascending" or a permutation',
            )
        return tdma_order
    try:
        order = tuple(_int("tdma_order", x, MAX_UGV) for x in tdma_order)
    except TypeError:
        _fail("tdma_order", f'must be "ascending" or a permutation, got {tdma_order!r}')
    if sorted(order) != list(range(n)):
        _fail("tdma_order", f"must be a permutation of 0..{n - 1}, got {order}")
    return order


def _check_uavs(v: dict[str, Any]) -> None:
    if isinstance(v["d"], str):
        _fail("d", f"must be a sequence of radii in m, got {v['d']!r}")
    try:
        d = tuple(_finite("d", x) for x in v["d"])
    except TypeError:
        d = (_finite("d", v["d"]),)
    for x in d:
        if not (math.isfinite(x) and x > 0):
            _fail("d", f"every orbit radius must be finite and > 0, got {d}")
    v["d"] = d
    if len(d) > MAX_UAV:
        _fail("d", f"{len(d)} UAVs exceed the limit {MAX_UAV}")
    if v["n_uav"] is None:
        v["n_uav"] = len(d)
    elif _int("n_uav", v["n_uav"]) != len(d):
        _fail("d", f"len(d) = {len(d)} must equal n_uav = {v['n_uav']}")
    v["n_uav"] = int(v["n_uav"])
    for name in ("V", "R_c", "q", "omega_max"):
        v[name] = _positive(name, v[name])
    if d and v["omega_max"] < v["V"] / min(d):
        _fail(
            "omega_max",
            f"{v['omega_max']} rad/s is below V / min(d) = {v['V'] / min(d):.6g} rad/s, "
            "so the smallest orbit is infeasible",
        )
    v["tau_h"] = _positive("tau_h", v["tau_h"])
    v["d_safe"] = _positive("d_safe", v["d_safe"])
    latency = v["actuation_latency"]
    if not 0 <= _int("actuation_latency", latency) <= MAX_ACTUATION_LATENCY:
        _fail(
            "actuation_latency",
            f"must be 0..{MAX_ACTUATION_LATENCY} steps, got {latency!r}",
        )
    v["actuation_latency"] = int(latency)
    if v["avoidance_trigger"] not in AVOIDANCE_TRIGGERS:
        _fail(
            "avoidance_trigger",
            f"unknown option {v['avoidance_trigger']!r}; choose one of {AVOIDANCE_TRIGGERS}",
        )


def _check_faults(v: dict[str, Any]) -> None:
    for name in ("packet_loss", "burst_p_enter", "burst_loss"):
        p = _finite(name, v[name])
        if not 0.0 <= p <= 1.0:
            _fail(name, f"is a probability in [0, 1], got {p}")
        v[name] = p
    p = _finite("burst_p_exit", v["burst_p_exit"])
    if not 0.0 < p <= 1.0:
        _fail(
            "burst_p_exit",
            f"is a probability in (0, 1] (0 never leaves the bad state), got {p}",
        )
    v["burst_p_exit"] = p
    counts = (("jammed_ugv", v["n_ugv"]), ("ugv_failure", v["n_ugv"]), ("uav_lost", len(v["d"])))
    for name, count in counts:
        value = v[name]
        if value is not None:
            if not 0 <= _int(name, value, MAX_UGV) < count:
                _fail(name, f"must be an index in 0..{count - 1}, got {value}")
            v[name] = int(value)
    for name, owner in (("ugv_failure_step", "ugv_failure"), ("uav_lost_step", "uav_lost")):
        value = v[name]
        if value is not None:
            if v[owner] is None:
                _fail(name, f"is set but {owner} is None")
            if _int(name, value, MAX_STEPS) < 0:
                _fail(name, f"must be >= 0, got {value}")
            v[name] = int(value)
    if v["forget_after"] is not None:
        if _int("forget_after", v["forget_after"], MAX_STEPS) < 1:
            _fail("forget_after", f"must be >= 1 step or None, got {v['forget_after']}")
        v["forget_after"] = int(v["forget_after"])


def _check_draws(v: Mapping[str, Any]) -> None:
    """Refuse initial conditions whose whole-set redraw (recon_env.sim.core.sample_initial_state)
    needs more than MAX_EXPECTED_DRAWS draws on average."""
    n, sep = v["n_ugv"], v["ugv_min_separation"]
    lo, hi = v["ugv_pos_range"]
    side = hi - lo
    # A redraw that can never succeed would loop forever: require the square to hold N
    # disks of diameter `sep` with a wide margin (packing density below 0.3).
    if sep > 0 and n * math.pi * (sep / 2) ** 2 > 0.3 * (side + sep) ** 2:
        _fail(
            "ugv_min_separation",
            f"{sep} m is too large to place {n} UGVs in ugv_pos_range {v['ugv_pos_range']}",
        )
    p_sep = _feasibility.separation_draw_probability(n, sep, side)
    p_conn = 1.0
    if v["graph"] == "knearest" and not v["allow_disconnected"]:
        estimate = _feasibility.knearest_connect_probability(n, v["knn_k"])
        p_conn = 1.0 if estimate is None else estimate
    p = p_sep * p_conn
    if p * MAX_EXPECTED_DRAWS < 1.0:
        field = "knn_k" if p_conn < p_sep else "ugv_min_separation"
        draws = f"{1.0 / p:.3g}" if p > 0 else "infinitely many"
        _fail(
            field,
            f"the initial UGV positions cannot be drawn quickly: one draw of {n} UGVs "
            f"in ugv_pos_range {v['ugv_pos_range']} succeeds with estimated probability "
            f"{p:.3g} (minimum separation {sep} m: {p_sep:.3g}; connected k-nearest "
            f"graph: {p_conn:.3g}), "
            f"so about {draws} whole-set redraws are needed (limit {MAX_EXPECTED_DRAWS}); "
            "widen ugv_pos_range, or lower ugv_min_separation or n_ugv"
            + (", or raise knn_k" if v["graph"] == "knearest" else ""),
        )


def _check_bounds(v: Mapping[str, Any]) -> None:
    """The worst-case state bounds must stay far inside float32."""
    pos, vel, _ = _bounds_of(v)
    K, T = v["episode_steps"], v["T"]
    if not vel <= STATE_LIMIT:
        _fail(
            "alpha_max",
            f"the velocity bound max|u(0)| + alpha_max T K = {vel:.3g} m/s (alpha_max = "
            f"{v['alpha_max']:.3g}, T = {T:.3g}, episode_steps = {K}) exceeds "
            f"{STATE_LIMIT:.0e}",
        )
    if not pos <= STATE_LIMIT:
        field = "V" if vel < v["V"] else "episode_steps"
        _fail(
            field,
            f"the position bound 2 (extent + K T max(|u|, V) sqrt 2) = {pos:.3g} m (V = "
            f"{v['V']:.3g}, velocity bound {vel:.3g}, T = {T:.3g}, episode_steps = {K}) "
            f"exceeds {STATE_LIMIT:.0e}",
        )


def _check_stability(v: Mapping[str, Any]) -> None:
    """Refuse a linearly unstable reference loop (docs/stability.md)."""
    n, a, T = v["n_ugv"], v["a"], v["T"]
    if n > _feasibility.STABILITY_MAX_N or a == 0.0:
        return
    gain = 2.0 * a * T**2
    order = tuple(range(n)) if isinstance(v["tdma_order"], str) else v["tdma_order"]
    key = (v["graph"], v["adjacency"], order, v["own_state"], v["delay_compensation"])
    for kappa in (v["kappa"], 0.0):  # along the links, and across them (no damping)
        radius = _feasibility.loop_relative_radius(*key, gain, kappa)
        if radius > 1.0 + _feasibility.STABILITY_TOL:
            _fail(
                "T",
                f"the UGV reference loop is unstable: the linearized TDMA cycle map "
                f"(docs/stability.md) has a relative mode of modulus {radius:.4g} > 1 per "
                f"cycle for the gain 2 a T^2 = {gain:.4g} (a = {a:.6g}, T = "
                f"{T:.6g}, kappa = {kappa:.3g}, graph = {v['graph']!r}, N = {n}); "
                "lower T or a, or set allow_unstable=True",
            )
