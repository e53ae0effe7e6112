"""The task layer, batched: autopilots, hooks, actions, rewards and episode ends over B envs.

:class:`BatchedTeam` sits between the physics (:class:`recon_env.sim.core.ReconCore`) and the
APIs: the PettingZoo ParallelEnv is a batch of one, the SB3 VecEnv and the benchmark step
many environments together. It owns no per-agent Python loops: actions, observations and
rewards are (B, n, ...) arrays per group.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from gymnasium import spaces

from recon_env.sim import kernels as kn
from recon_env.sim.conditions import EnvConditions
from recon_env.sim.config import ReconConfig
from recon_env.sim.core import (
    ArrayPool,
    EnvIds,
    FusedOutputs,
    InitialStates,
    ReconCore,
    Rngs,
    check_env_ids,
)
from recon_env.sim.kernels.compile import compiled_entry
from recon_env.task.controllers import CoreAutopilot
from recon_env.task.hooks import (
    GROUPS,
    StepSource,
    World,
    compiled_form,
    read_only,
    resolve_observation_fn,
    resolve_reward_fn,
)
from recon_env.task.observations import OnBoardObserver, uav_layout, ugv_layout

ACTION_DIM = {"ugv": 2, "uav": 1}
# placeholder arrays for the outputs a fused pass does not produce (the kernel never writes
# them; shared, never handed out): {(dtype, ndim): array}
_EMPTY = {
    (dt, nd): np.empty((0,) * nd, dtype=dt)
    for dt in (np.float32, np.float64, np.int64)
    for nd in (1, 2, 3)
}


def agent_names(config: ReconConfig) -> dict[str, list[str]]:
    """Agent names per group: ``ugv_0 .. ugv_{N-1}``, ``uav_0 .. uav_{M-1}`` (docs/model.md 6)."""
    return {
        "ugv": [f"ugv_{i}" for i in range(config.n_ugv)],
        "uav": [f"uav_{m}" for m in range(config.n_uav)],
    }


class UnknownAgentError(KeyError, ValueError):
    """An agent name that is not an agent of the environment.

    A :class:`KeyError` (a lookup by name failed) and a :class:`ValueError` (a bad argument),
    so handlers of either keep working; ``agent`` is the name, ``valid`` the agents there are.
    """

    def __init__(self, agent: object, valid: Sequence[str], note: str = "") -> None:
        self.agent, self.valid = agent, tuple(valid)
        listed = _name_ranges(self.valid) if self.valid else "none (learners=())"
        super().__init__(f"unknown agent {agent!r}{note}; the agents here: {listed}")

    def __str__(self) -> str:  # KeyError's own str() would quote the message
        return str(self.args[0])


def _name_ranges(names: Sequence[str]) -> str:
    """``ugv_0..ugv_6, uav_0..uav_3`` for the agent names of :func:`agent_names` order."""
    runs: list[list[str]] = []
    for a in names:
        if runs and runs[-1][0].rsplit("_", 1)[0] == a.rsplit("_", 1)[0]:
            runs[-1].append(a)
        else:
            runs.append([a])
    return ", ".join(r[0] if len(r) == 1 else f"{r[0]}..{r[-1]}" for r in runs)


#: dtype kinds accepted as actions: floats, signed and unsigned integers, and booleans (0 or
#: 1), the dtypes that cast safely to a float Box (what Gymnasium's ``Box.contains`` accepts).
#: Complex numbers, strings, dates, durations and objects are rejected: numpy would drop an
#: imaginary part, parse a string or count nanoseconds.
REAL_KINDS = frozenset("biuf")


#: action dtypes (native byte order) that prepare_kernel reads without a conversion first
_READ_AS_IS = (np.dtype(np.float32), np.dtype(np.float64))
#: :func:`compiled_entry` of prepare_kernel for actions of each dtype of _READ_AS_IS, resolved
#: on first use (module state: the entry points do not pickle)
_PREPARE_ENTRIES: dict[np.dtype, Callable[..., Any]] = {}


def check_real(values: np.ndarray, what: str) -> None:
    """Raise ``ValueError`` naming ``what`` unless ``values`` has a real numeric dtype."""
    if values.dtype.kind not in REAL_KINDS:
        raise ValueError(
            f"{what} has dtype {values.dtype}: actions must be real numbers (float, integer "
            "or bool dtypes; complex numbers, strings, dates and objects are rejected)"
        )


@dataclass(frozen=True, kw_only=True)
class TaskOptions:
    """How a task presents the team to its learners; one object, built once by each entry
    point (the PettingZoo env, the Gymnasium views, the SB3 VecEnv) and handed to
    :class:`BatchedTeam`.

    observation_fn, reward_fn: hooks or registered names (:mod:`recon_env.task.hooks`); names are
        checked here, and each team resolves its own hook instances.
    normalize_actions: actions in [-1, 1], scaled to +-alpha_max [m/s^2] (UGV) and
        +-omega_max [rad/s] (UAV); ``False``: physical actions in those boxes.
    terminate_on_collision: every agent terminates when two UGVs come closer than
        ``ugv_collision_radius`` [m] or two UAVs closer than ``uav_collision_radius`` [m].
    observation_dtype: dtype of the observations, ``numpy.float32`` or ``numpy.float64``.

    The defaults are every entry point's: normalized actions, float32 observations. Unknown
    keywords raise ``TypeError`` naming them and listing the fields; bad values raise
    ``ValueError`` naming the field.
    """

    observation_fn: Any = None
    reward_fn: Any = None
    normalize_actions: bool = True
    terminate_on_collision: bool = False
    ugv_collision_radius: float = 0.05
    uav_collision_radius: float = 0.02
    observation_dtype: Any = np.float32

    def __new__(cls, *args: Any, **kwargs: Any) -> TaskOptions:
        unknown = sorted(set(kwargs) - set(task_option_names()))
        if unknown:
            raise TypeError(
                f"TaskOptions: unknown keyword(s) {', '.join(unknown)}; valid: "
                + ", ".join(task_option_names())
            )
        return super().__new__(cls)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        resolve_observation_fn(self.observation_fn)  # unknown names and bad objects fail now
        resolve_reward_fn(self.reward_fn)
        for name in ("normalize_actions", "terminate_on_collision"):
            value = getattr(self, name)
            if not isinstance(value, bool | np.bool_):
                raise ValueError(f"TaskOptions.{name}: must be True or False, got {value!r}")
            set_(self, name, bool(value))
        for name in ("ugv_collision_radius", "uav_collision_radius"):
            value = getattr(self, name)
            if isinstance(value, bool | np.bool_) or not isinstance(value, numbers.Real):
                raise ValueError(f"TaskOptions.{name}: must be a real number, got {value!r}")
            try:
                radius = float(value)
            except OverflowError:
                radius = math.inf
            if not (math.isfinite(radius) and radius >= 0):
                raise ValueError(f"TaskOptions.{name}: must be finite and >= 0, got {value!r}")
            set_(self, name, radius)
        try:
            dtype = np.dtype(self.observation_dtype)
        except TypeError:
            dtype = None
        if dtype not in (np.float32, np.float64):
            raise ValueError(
                f"TaskOptions.observation_dtype: float32 or float64, got {self.observation_dtype!r}"
            )
        set_(self, "observation_dtype", dtype)

    def replace(self, **changes: Any) -> TaskOptions:
        """A copy with ``changes`` (checked like the constructor's keywords)."""
        return dataclasses.replace(self, **changes)


def task_option_names() -> tuple[str, ...]:
    """The fields of :class:`TaskOptions`, in order."""
    return tuple(f.name for f in dataclasses.fields(TaskOptions))


#: What :class:`BatchedTeam` uses when it is given no :class:`TaskOptions`: the simulator-
#: facing layer's defaults (physical actions, float64 observations), as the benchmark and the
#: rollouts feed their policies. The APIs hand it a TaskOptions of their own.
RAW_TASK_DEFAULTS: dict[str, Any] = {"normalize_actions": False, "observation_dtype": np.float64}


def split_task_keywords(
    entry: str,
    config: ReconConfig | None,
    keywords: Mapping[str, Any],
    options: TaskOptions | None = None,
    own: Sequence[str] = (),
) -> tuple[ReconConfig, TaskOptions]:
    """The configuration and the task options of an entry point's keywords.

    ``keywords`` may hold :class:`TaskOptions` fields (applied over ``options``, default
    ``TaskOptions()``) and :class:`ReconConfig` fields (applied over ``config``, default the
    paper preset). Anything else raises ``TypeError`` naming it and listing what ``entry``
    takes: its own arguments ``own``, the task options and the configuration fields; the
    message starts in Python's own wording, ``ENTRY() got an unexpected keyword argument
    'x'``, which wrappers read (TorchRL's ``GymEnv`` retries without ``frameskip`` on it).
    """
    cfg = ReconConfig.paper() if config is None else config
    if not isinstance(cfg, ReconConfig):
        raise TypeError(f"{entry}: config must be a ReconConfig, got {type(cfg).__name__}")
    if options is not None and not isinstance(options, TaskOptions):
        raise TypeError(f"{entry}: options must be a TaskOptions, got {type(options).__name__}")
    opt_names = task_option_names()
    cfg_names = [f.name for f in dataclasses.fields(ReconConfig) if f.init]
    unknown = [k for k in keywords if k not in opt_names and k not in cfg_names]
    if unknown:
        raise TypeError(
            f"{entry}() got an unexpected keyword argument {unknown[0]!r}; unknown keyword(s) "
            f"{', '.join(map(repr, unknown))}. Valid: "
            + (f"its arguments {', '.join(own)}; " if own else "")
            + f"task options {', '.join(opt_names)}; "
            + f"ReconConfig fields {', '.join(cfg_names)}"
        )
    changes = {k: v for k, v in keywords.items() if k in opt_names}
    if options is None:
        options = TaskOptions(**changes)
    elif changes:
        options = options.replace(**changes)
    fields = {k: v for k, v in keywords.items() if k not in opt_names}
    return (cfg.replace(**fields) if fields else cfg), options


def check_learners(learners: Iterable[str] | str) -> tuple[str, ...]:
    """Validate a learner-group selection; returns it in canonical order."""
    chosen = (learners,) if isinstance(learners, str) else tuple(learners)
    for g in chosen:
        if g not in GROUPS:
            raise ValueError(f"learners: unknown group {g!r}; choose from {GROUPS}")
    if len(set(chosen)) != len(chosen):
        raise ValueError(f"learners: repeated group in {chosen}")
    return tuple(g for g in GROUPS if g in chosen)


class BatchedTeam:
    """B environments of one configuration with learner groups acting through arrays.

    Parameters
    ----------
    config: the model. batch_size: B.
    learners: groups whose actions are given to :meth:`step`; the others fly on their
        reference controllers (acting from the float64 on-board observations).
    options: a :class:`TaskOptions` (hooks, action normalization, collision ends, the dtype
        of :meth:`api_observations`), as the APIs build it; or, without it, its fields as
        keywords over :data:`RAW_TASK_DEFAULTS` (physical actions, float64 observations).
    conditions: None, or a :class:`recon_env.sim.conditions.EnvConditions`: every reset of
        environment b (partial resets included) draws the conditions of its next episode e
        (the latency and the faults, :data:`recon_env.sim.conditions.CONDITION_FIELDS`) from
        ``conditions.seed_of(b, e)`` over ``config`` (the graph and the rest stay
        ``config``'s); :attr:`episodes` counts the resets, :attr:`env_configs` holds the
        drawn configurations. Environment b then runs as a batch of one built with its
        configuration and reset with the same generator, bit for bit. The observation spaces
        must not depend on the latency (the delay-aware hooks show a fixed window).

    With hooks that declare a compiled form (``hook.compiled()``,
    :func:`recon_env.task.hooks.compiled_form`: the built-in ``OnBoardObservation``, the body-frame
    ``"uav_body"``, ``TeamReward``, ``UAVOrbitReward``, ``ShapedUAVReward``,
    ``UGVFlockReward``; not their subclasses unless they declare their own) one compiled pass after
    each step computes the autopilots, the learners' observations as the APIs return them,
    the reward terms and the rewards (:data:`recon_env.sim.kernels.team_outputs_kernel`), with the
    same functions the hooks call, so the results are the hooks' bit for bit (tested); other
    hooks are called. Without learners the same pass computes the autopilots alone.
    """

    def __init__(
        self,
        config: ReconConfig,
        batch_size: int = 1,
        *,
        learners: Iterable[str] = GROUPS,
        options: TaskOptions | None = None,
        conditions: EnvConditions | None = None,
        **option_fields: Any,
    ) -> None:
        if not isinstance(config, ReconConfig):
            raise TypeError(f"config must be a ReconConfig, got {type(config).__name__}")
        if conditions is not None and not isinstance(conditions, EnvConditions):
            raise TypeError(
                f"conditions must be None or an EnvConditions, got {type(conditions).__name__}"
            )
        self.config = config
        self.conditions = conditions
        self.learners = check_learners(learners)
        self._learner_set = frozenset(self.learners)
        if options is None:
            options = TaskOptions(**{**RAW_TASK_DEFAULTS, **option_fields})
        elif not isinstance(options, TaskOptions):
            raise TypeError(f"options must be a TaskOptions, got {type(options).__name__}")
        elif option_fields:
            raise TypeError(
                f"BatchedTeam: give the task options in options= or as keywords, not both "
                f"(keywords: {sorted(option_fields)})"
            )
        self.options = options
        self.normalize_actions = options.normalize_actions
        self.terminate_on_collision = options.terminate_on_collision
        self.ugv_collision_radius = options.ugv_collision_radius
        self.uav_collision_radius = options.uav_collision_radius
        self.observation_fn = resolve_observation_fn(options.observation_fn)
        self.reward_fn = resolve_reward_fn(options.reward_fn)
        self.names = agent_names(config)
        self.scale = {"ugv": config.alpha_max, "uav": config.omega_max}
        self.layouts = {"ugv": ugv_layout(config), "uav": uav_layout(config)}
        self._autopilot = CoreAutopilot(config)
        if conditions is None:
            self.core = ReconCore(config, batch_size)
        else:
            self.core = ReconCore(
                config,
                batch_size,
                per_env_conditions=True,
                max_latency=max(conditions.max_latency, config.actuation_latency),
            )
        self.B = self.core.B
        #: (B,) int64: the resets of each environment so far (its current episode + 1)
        self.episodes = np.zeros(self.B, dtype=np.int64)
        # the clip flags of a group flown by its autopilot: none (shared, read-only)
        self._no_clip = {g: np.zeros((self.B, len(self.names[g])), dtype=bool) for g in GROUPS}
        for flags in self._no_clip.values():
            flags.setflags(write=False)
        # per learner group: (agents, action dim, box bound, scale to physical units)
        self._action_plan = {
            g: (
                len(self.names[g]),
                ACTION_DIM[g],
                1.0 if self.normalize_actions else float(self.scale[g]),
                float(self.scale[g]) if self.normalize_actions else 1.0,
            )
            for g in GROUPS
        }
        # the prepared actions and clip flags of each group: new or recycled arrays
        self._prepare_pools = {
            g: (
                ArrayPool(),
                (((self.B, n, dim), np.dtype(np.float64)), ((self.B, n), np.dtype(np.bool_))),
            )
            for g, (n, dim, _, _) in self._action_plan.items()
        }
        self._observer = OnBoardObserver(config)
        self._graph_views: tuple[Any, Any] = (None, None)
        self._observed = False  # a reset has run: the state, the outputs and the world exist
        self._world: World | None = None
        self._out: FusedOutputs | None = None
        self._avoiding: np.ndarray | None = None
        self.observation_dtype = options.observation_dtype
        boxes = self.observation_fn.spaces(config)
        if conditions is not None:
            _check_spaces_fixed(self.observation_fn, config, boxes, conditions)
        cast = lambda a: np.ascontiguousarray(  # noqa: E731 - the box as the dtype holds it
            np.asarray(a).astype(self.observation_dtype), dtype=np.float64
        )
        self._api_limits = {g: (cast(boxes[g].low), cast(boxes[g].high)) for g in self.learners}
        # the built-in hooks computed in one compiled pass (see the class docstring)
        # (each hook says what it is compiled to: hook.compiled(), recon_env.task.hooks)
        obs_form = compiled_form(self.observation_fn, "observation")
        uav_rows = obs_form.get("uav")
        body = "uav" in self.learners and uav_rows is not None and uav_rows.kernel == "uav_body"
        self._fused_obs = set(obs_form) == set(GROUPS)
        self._fused_rewards = {
            g: c for g, c in compiled_form(self.reward_fn, "reward").items() if g in self.learners
        }
        self._reward_w = {g: c.weights for g, c in self._fused_rewards.items()}
        # with no learners (the closed loop) the pass computes the autopilots alone: the same
        # bits as recon_env.task.controllers.CoreAutopilot, and one kernel compiled for every API
        self._fused = not self.learners or self._fused_obs or bool(self._fused_rewards)
        self._flags = np.zeros(kn.N_OUTPUT_FLAGS, dtype=np.int64)  # what the fused pass computes
        self._flags[kn.O.ugv_autopilot] = "ugv" not in self.learners
        self._flags[kn.O.ugv_obs] = self._fused_obs and "ugv" in self.learners
        self._flags[kn.O.uav_obs] = self._fused_obs and "uav" in self.learners
        self._flags[kn.O.ugv_reward] = "ugv" in self._fused_rewards
        self._flags[kn.O.uav_reward] = "uav" in self._fused_rewards
        self._flags[kn.O.uav_body] = body
        uav_reward = self._fused_rewards.get("uav")
        self._flags[kn.O.uav_shaped] = uav_reward is not None and uav_reward.kernel == "uav_shaped"
        self._api_obs: dict[str, np.ndarray] = {}
        self._builtin_out: dict[str, np.ndarray] = {}
        self._plan_fused_outputs()

    def _plan_fused_outputs(self) -> None:
        """What :meth:`_fused_outputs` does each step, decided once: the FusedOutputs fields
        filled in a new array each step (``_out_fresh``: (shape, dtype) of the fields at
        ``_out_index``, taken from ``_out_pool``: recycled where nothing refers to them any
        more, :class:`recon_env.sim.core.ArrayPool`) and the others
        (``_out_template``: the box limits, the reward weights and shared placeholders that
        the kernel never writes)."""
        f, dt = [bool(x) for x in self._flags], self.observation_dtype
        B, N, M, S = self.B, self.core.N, self.core.M, self.core.S
        self._ugv_ref_on, self._ugv_on = f[kn.O.ugv_autopilot], f[kn.O.ugv_obs]
        self._uav_on = f[kn.O.uav_obs]
        self._ugv_terms_on = f[kn.O.ugv_obs] or f[kn.O.ugv_reward]
        self._uav_terms_on = f[kn.O.uav_obs] or f[kn.O.uav_reward]
        dims = {g: low.shape[0] for g, (low, _) in self._api_limits.items()}
        fresh = {  # field: (computed, shape, dtype)
            "ugv_ref": (self._ugv_ref_on, (B, N, 2), np.float64),
            "uav_ref": (True, (B, M), np.float64),
            "uav_active": (True, (B, M), np.bool_),
            "ugv_obs": (self._ugv_on, (B, N, dims.get("ugv", 0)), dt.type),
            "ugv_ages": (self._ugv_on, (B, N, S), np.int64),
            "uav_obs": (self._uav_on, (B, M, dims.get("uav", 0)), dt.type),
            "ugv_terms": (self._ugv_terms_on, (4, B, N), np.float64),
            "uav_terms": (self._uav_terms_on, (2, B, M), np.float64),
            "ugv_reward": (f[kn.O.ugv_reward], (B, N), np.float64),
            "uav_reward": (f[kn.O.uav_reward], (B, M), np.float64),
        }
        empty1 = _EMPTY[np.float64, 1]
        fixed = {"ugv_w": self._reward_w.get("ugv", empty1)}
        fixed["uav_w"] = self._reward_w.get("uav", empty1)
        for g, on in (("ugv", self._ugv_on), ("uav", self._uav_on)):
            fixed[f"{g}_low"], fixed[f"{g}_high"] = self._api_limits[g] if on else (empty1,) * 2
        self._out_template, fresh_fields, self._out_index = [], [], []
        for i, name in enumerate(FusedOutputs._fields):
            if name in fixed:
                self._out_template.append(fixed[name])
                continue
            on, shape, dtype = fresh[name]
            self._out_template.append(None if on else _EMPTY[dtype, len(shape)])
            if on:
                fresh_fields.append((shape, np.dtype(dtype)))
                self._out_index.append(i)
        self._out_fresh = tuple(fresh_fields)
        # the fields set read-only below (recycled arrays are made writable for the kernel)
        locked = ["uav_active", "ugv_ages", "ugv_terms", "uav_terms"]
        self._out_locked = tuple(i for i in self._out_index if FusedOutputs._fields[i] in locked)
        self._out_pool = ArrayPool()  # the fresh fields, recycled once unreferenced
        rewards = {"ugv": FusedOutputs._fields.index("ugv_reward")}
        rewards["uav"] = FusedOutputs._fields.index("uav_reward")
        # finish: the group mean of a shared reward; the kernel's array as it is otherwise
        self._reward_finish = [(g, rewards[g], c.finish) for g, c in self._fused_rewards.items()]

    # ------------------------------------------------------------------ episode
    def reset(
        self, rngs: Rngs, initial_states: InitialStates = None, env_ids: EnvIds = None
    ) -> None:
        """Reset all environments, or those in ``env_ids`` (distinct ids or a boolean mask of
        length B, :func:`recon_env.sim.core.check_env_ids`; see :meth:`ReconCore.reset`); with
        ``conditions``, each one's next episode is drawn (see the class doc)."""
        B, N, M = self.B, self.config.n_ugv, self.config.n_uav
        env_ids = check_env_ids(env_ids, B)
        configs = None
        if self.conditions is not None:
            ids = range(B) if env_ids is None else env_ids.tolist()
            if len(ids) != len(rngs):  # before anything is drawn or counted
                raise ValueError(f"reset needs {len(ids)} generators, got {len(rngs)}")
            draw, episodes = self.conditions.draw, self.episodes
            configs = [draw(b, int(episodes[b]), self.config) for b in ids]
        self.core.reset(rngs, initial_states, env_ids, configs)
        if env_ids is not None and env_ids.size == 0:  # nothing was reset
            return
        if configs is not None:
            self.episodes = self.episodes.copy()
            self.episodes[np.asarray(list(ids), dtype=np.int64)] += 1
        if env_ids is None or not self._observed:
            self._alpha = np.zeros((B, N, 2))
            self._omega = np.zeros((B, M))
            self.clipped = {g: np.zeros((B, len(self.names[g])), dtype=bool) for g in GROUPS}
        else:
            self._alpha, self._omega = self._alpha.copy(), self._omega.copy()
            self._alpha[env_ids], self._omega[env_ids] = 0.0, 0.0
            for g in GROUPS:
                self.clipped[g] = self.clipped[g].copy()
                self.clipped[g][env_ids] = False
        self._observe()

    @property
    def env_configs(self) -> list[ReconConfig]:
        """The configuration of each environment's current episode (``config`` for every
        environment without ``conditions``)."""
        return self.core.env_configs

    def prepare(self, group: str, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Physical actions (B, n, dim) from a learner group's raw actions of that shape, and
        the (B, n) flags of the entries that were outside the box and got clipped.

        Non-finite entries raise ``ValueError`` naming the agent (and the environment when
        B > 1); a dtype or a shape that :meth:`group_actions` refuses, naming the group.
        """
        return self._prepare(group, self.group_actions(group, actions))

    def _prepare(self, group: str, arr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`prepare` of actions that :meth:`group_actions` has checked (real dtype,
        shape (B, n, dim)): the compiled clip, scale and finite check, into new or recycled
        (B, n, dim) float64 and (B, n) arrays.

        The kernel reads writable, aligned, C-contiguous float32 and float64 arrays as they
        are (as float64: the same bits as converting first); any other dtype, byte order or
        layout is converted to a new float64 C-contiguous array first. So its argument types
        are one of two at every call, and its compiled entry point for each is called
        directly (:func:`compiled_entry`, resolved once per process). The ParallelEnv's
        float32 actions: 2.3 us a group per step, 4.5 us with the copy and reshapes."""
        _, _, bound, scale = self._action_plan[group]
        flags = arr.flags
        if arr.dtype not in _READ_AS_IS or not (
            flags.c_contiguous and flags.aligned and flags.writeable
        ):  # the two types of the entry points: anything else becomes a new float64 array
            arr = np.array(arr, dtype=np.float64, order="C")
        pool, plan = self._prepare_pools[group]
        out, over = pool.take(plan)  # recycled once nothing refers to them (ArrayPool)
        entry = _PREPARE_ENTRIES.get(arr.dtype)
        if entry is None:
            entry = _PREPARE_ENTRIES[arr.dtype] = compiled_entry(
                kn.prepare_kernel, out, over, arr, bound, scale
            )
        bad = entry(out, over, arr, bound, scale)
        if bad >= 0:
            b, i = divmod(int(bad), arr.shape[1])
            where = f" in environment {b}" if self.B > 1 else ""
            value = np.asarray(arr[b, i], dtype=np.float64)
            raise ValueError(
                f"action of agent {self.names[group][i]!r}{where} is not finite: {value}"
            )
        return out, over

    def group_actions(self, group: str, actions: Any) -> np.ndarray:
        """A learner group's raw actions as an array of exactly (B, n, dim), unconverted.

        ``ValueError`` naming the group for a dtype that is not real (:func:`check_real`:
        complex numbers, strings, objects) or another shape (nothing is broadcast: ``()`` or
        ``(n, dim)`` is refused, not repeated over the environments). Finiteness is checked
        by :meth:`prepare`.
        """
        try:
            arr = np.asarray(actions)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{group} actions are not numeric: {exc}") from None
        check_real(arr, f"{group} actions")
        expected = (self.B, len(self.names[group]), ACTION_DIM[group])
        if arr.shape != expected:
            raise ValueError(
                f"{group} actions have shape {arr.shape}, expected {expected} "
                "(environments, agents, action dim; nothing is broadcast)"
            )
        return arr

    def check_actions(self, actions: Mapping[str, Any]) -> dict[str, np.ndarray]:
        """{group: (B, n, dim) array} of the learner groups' raw actions, checked as
        :meth:`step` checks them before anything changes: the groups (missing, not learners),
        each group's dtype and shape (:meth:`group_actions`)."""
        if not isinstance(actions, Mapping):
            raise TypeError(f"actions must be a dict group -> array, got {type(actions).__name__}")
        if actions.keys() != self._learner_set:
            missing = [g for g in self.learners if g not in actions]
            if missing:
                raise ValueError(f"missing actions for group(s) {missing}")
            extra = [g for g in actions if g not in self.learners]
            if extra:
                raise ValueError(
                    f"group(s) {extra} are not learners here (learners: {self.learners})"
                )
        return {g: self.group_actions(g, actions[g]) for g in self.learners}

    def step(self, actions: Mapping[str, np.ndarray]) -> None:
        """Advance every environment one step.

        actions: for each learner group, raw actions (B, n, dim) as for :meth:`prepare`
        (normalized if ``normalize_actions``). Everything is validated before the state
        changes (:meth:`check_actions`, then the finite check of :meth:`prepare`); before the
        first :meth:`reset` it raises ``RuntimeError``.
        """
        if not self._observed:
            raise RuntimeError("BatchedTeam: call reset() before step()")
        self.step_checked(self.check_actions(actions))

    def step_checked(self, actions: Mapping[str, np.ndarray]) -> None:
        """:meth:`step` of actions as :meth:`check_actions` returns them: for each learner
        group a (B, n, dim) array of a real dtype (the caller has checked the groups, the
        dtypes and the shapes; entry points that gather the arrays themselves check them
        there). The finite check still runs here, before the state changes."""
        if not self._observed:
            raise RuntimeError("BatchedTeam: call reset() before step()")
        learners = self._learner_set
        if "ugv" in learners:
            alpha, ugv_over = self._prepare("ugv", actions["ugv"])
        else:
            # set at every reset and step when the UGVs fly their autopilot
            alpha, ugv_over = cast(np.ndarray, self._ref_alpha), self._no_clip["ugv"]
        if "uav" in learners:
            omega, uav_over = self._prepare("uav", actions["uav"])
            omega = omega.reshape(omega.shape[:2])
        else:
            omega, uav_over = self._ref_omega, self._no_clip["uav"]
        self._alpha, self._omega = self.core.advance(alpha, omega)
        self.clipped = {"ugv": ugv_over, "uav": uav_over}
        self._observe()

    # ------------------------------------------------------------------ results
    def _observe(self) -> None:
        """The autopilots' next actions after a step or a reset (with the built-in hooks in
        the one pass of :meth:`_fused_outputs`, which also computes the observations and
        rewards); the :attr:`world` of the step is built on first access."""
        core = self.core
        if self._fused:
            self._fused_outputs()
        else:
            self._ref_omega, self._avoiding = self._autopilot.uav(core)
            self._ref_alpha = self._autopilot.ugv(core) if "ugv" not in self.learners else None
            self._out = None
        self._world = None
        self._observed = True

    @property
    def world(self) -> World | None:
        """The read-only :class:`World` of the current step (what the hooks see); None before
        the first :meth:`reset`. Built on first access during a step from the arrays of that
        step (the core replaces its arrays at every step, never writes them in place), so a
        step whose callers never look at it (the ParallelEnv with the built-in hooks) does
        not build it."""
        world = self._world
        if world is None and self._observed:
            world = self._world = self._make_world()
        return world

    def _make_world(self) -> World:
        core, ro, out = self.core, read_only, self._out
        if self._graph_views[0] is not core.nbr:  # new per-environment graphs (knearest)
            self._graph_views = (core.nbr, (ro(core.nbr), ro(core.deg)))
        derived: dict[str, Any] = {}
        if out is not None:  # what the fused pass computed, by the World's memo names
            if self._ugv_on:
                derived["ugv_ages"] = out.ugv_ages
            if self._ugv_terms_on:
                derived["ugv_terms"] = tuple(out.ugv_terms)
            if self._uav_terms_on:
                derived["uav_terms"] = tuple(out.uav_terms)
        return World.make(
            config=self.config,
            k=ro(core.k),
            ugv_pos=ro(core.ugv_pos),
            ugv_vel=ro(core.ugv_vel),
            ugv_cen=ro(core.ugv_cen),
            adjacency=core.adjacency,
            ugv_neighbours=self._graph_views[1],
            uav_pos=ro(core.uav_pos),
            uav_heading=ro(core.uav_heading),
            uav_chat=ro(core.chat),
            ugv_alpha=ro(self._alpha),
            uav_omega=ro(self._omega),
            uav_avoiding=ro(self._avoiding),
            source=StepSource(core, self._observer),
            derived=derived,
        )

    def _fused_outputs(self) -> None:
        """One compiled pass for the built-in hooks (:meth:`ReconCore.fused_outputs`): sets the
        autopilots' actions, the API observations, the built-in rewards, the avoidance flags
        and ``_out``, whose reward terms and table ages the World and :meth:`metrics` hand
        out instead of computing them again. The arrays are new each step or
        recycled ones that nothing refers to any more (:meth:`_plan_fused_outputs`): never
        one handed out before; those handed out as they are become read-only."""
        fields = self._out_template.copy()
        for i, a in zip(self._out_index, self._out_pool.take(self._out_fresh), strict=True):
            fields[i] = a
        for i in self._out_locked:  # made read-only at a step before, now free again
            fields[i].setflags(write=True)
        out = tuple.__new__(FusedOutputs, fields)  # _make less its length check (by plan)
        self.core.fused_outputs(self._flags, self._omega, out)
        self._out = out
        self._ref_omega, self._ref_alpha = out.uav_ref, (out.ugv_ref if self._ugv_ref_on else None)
        self._avoiding = avoiding = out.uav_active
        avoiding.setflags(write=False)  # owned here: read-only in place (never a kernel input)
        if self._ugv_on:
            self._api_obs = (
                {"ugv": out.ugv_obs, "uav": out.uav_obs} if self._uav_on else {"ugv": out.ugv_obs}
            )
            out.ugv_ages.setflags(write=False)
        else:
            self._api_obs = {"uav": out.uav_obs} if self._uav_on else {}
        self._builtin_out = builtin = {}
        for g, i, finish in self._reward_finish:
            builtin[g] = out[i] if finish is None else finish(out[i])
        if self._ugv_terms_on:
            out.ugv_terms.setflags(write=False)  # (views inherit it)
        if self._uav_terms_on:
            out.uav_terms.setflags(write=False)

    def reference_actions(self, group: str) -> np.ndarray:
        """(B, n, dim) physical actions of ``group``'s reference controller at the current step
        (what its autopilot would fly now), computed from the default on-board observations.

        Used to fly one learner among autopilots of its own group (``recon_env.envs.gym_envs``).
        """
        if group not in GROUPS:
            raise ValueError(f"unknown group {group!r}; choose from {GROUPS}")
        if not self._observed:
            raise RuntimeError("call reset() before reference_actions()")
        if group == "uav":
            return np.asarray(self._ref_omega, dtype=np.float64)[..., None]
        if self._ref_alpha is None:
            self._ref_alpha = self._autopilot.ugv(self.core)
        return np.asarray(self._ref_alpha, dtype=np.float64)

    def observations(self) -> dict[str, np.ndarray]:
        """The observation hook's output per learner group, (B, n, D) float64, made finite."""
        out = self.observation_fn(self.world)
        result = {}
        for g in self.learners:
            arr = np.asarray(out[g], dtype=np.float64)
            result[g] = arr if kn.all_finite(arr) else np.nan_to_num(arr, nan=0.0)
        return result

    def api_observations(self) -> dict[str, np.ndarray]:
        """Per learner group, (B, n, D) observations as the APIs return them: the hook's,
        made finite, clipped into its Box and cast to ``observation_dtype`` (arrays of this
        step, not shared with the state; with the built-in observation hook the same arrays
        for every call during a step)."""
        out = dict(self._api_obs) if self._fused_obs else {}
        if len(out) == len(self.learners):  # all from the fused pass
            return out
        missing = [g for g in self.learners if g not in out]
        if missing:
            obs = self.observations()
            for g in missing:
                arr = np.ascontiguousarray(obs[g])
                low, high = self._api_limits[g]
                if arr.shape[-1:] != low.shape:
                    raise ValueError(
                        f"observation_fn returned shape {arr.shape} for {g}; its space has "
                        f"{low.shape[0]} values"
                    )
                res = np.empty(arr.shape, dtype=self.observation_dtype)
                flat = arr.reshape(-1, low.shape[0])
                kn.clip_cast(flat.shape[0], res.reshape(flat.shape), flat, low, high)
                out[g] = res
        return out

    def rewards(self) -> dict[str, np.ndarray]:
        """The reward hook's output per learner group, (B, n) float64 (0 where left out)."""
        if len(self._builtin_out) == len(self.learners):  # all from the fused pass
            return dict(self._builtin_out)
        r = None
        out = {}
        for g in self.learners:
            if g in self._builtin_out:  # the built-in hook's result, from the fused pass
                out[g] = self._builtin_out[g]
                continue
            n = len(self.names[g])
            r = self.reward_fn(self.world) if r is None else r
            arr = r.get(g)
            arr = np.zeros((self.B, n)) if arr is None else np.asarray(arr, dtype=np.float64)
            if arr.shape != (self.B, n):
                raise ValueError(f"reward_fn returned shape {arr.shape} for {g}, not {(self.B, n)}")
            if not kn.all_finite(arr):
                b, i = np.argwhere(~np.isfinite(arr))[0]
                raise FloatingPointError(
                    f"reward_fn returned {arr[b, i]} for agent {self.names[g][i]!r}"
                )
            out[g] = arr
        return out

    def truncated(self) -> np.ndarray:
        """(B,) bool: the episode length is reached."""
        return self.core.k >= self.config.episode_steps

    def truncated_at(self, b: int) -> bool:
        """``truncated()[b]`` as a Python bool, without the array comparison (the
        single-environment APIs ask every step)."""
        return self.core.k.item(b) >= self.config.episode_steps

    def terminated(self) -> np.ndarray:
        """(B,) bool: a collision ended the episode (``terminate_on_collision``)."""
        if not self.terminate_on_collision:
            return np.zeros(self.B, dtype=bool)
        w = self.world
        return (w.ugv_separation() < self.ugv_collision_radius).any(axis=-1) | (
            w.uav_separation() < self.uav_collision_radius
        ).any(axis=-1)

    def metrics(self, groups: Iterable[str] = GROUPS) -> dict[str, np.ndarray]:
        """Per-agent metrics of the current step (the envs' infos,
        :data:`recon_env.task.infos.INFO_KEYS`), batched: ``{metric: (B, n[, ...]) array}`` for the
        agents of ``groups``; read-only arrays of this step. With the built-in hooks the
        values of the fused pass (the World's, without building it)."""
        out: dict[str, np.ndarray] = {}
        fused = self._out
        if "ugv" in groups:
            if fused is not None and self._ugv_on:
                terms = fused.ugv_terms
                out["ugv_ages"] = fused.ugv_ages
                out["ugv_min_distance"] = terms[2]
                out["ugv_velocity_error"] = terms[3]
            else:
                w = self.world
                out["ugv_ages"] = w.ugv_ages()
                out["ugv_min_distance"] = w.ugv_separation()
                out["ugv_velocity_error"] = w.ugv_velocity_error()
        if "uav" in groups:
            if fused is not None and self._uav_terms_on:
                terms = fused.uav_terms
                out["uav_radius_error"] = terms[0]
                out["uav_avoiding"] = cast(np.ndarray, self._avoiding)  # set by the step
                out["uav_min_separation"] = terms[1]
                out["uav_omega"] = read_only(self._omega)
            else:
                w = self.world
                out["uav_radius_error"] = w.uav_radius_error()
                out["uav_avoiding"] = np.asarray(w.uav_avoiding)
                out["uav_min_separation"] = w.uav_separation()
                out["uav_omega"] = np.asarray(w.uav_omega)
        return out

    # ------------------------------------------------------------------ spaces
    def action_space(self, group: str) -> spaces.Box:
        """One agent's action Box: [-1, 1] if ``normalize_actions``, else the physical bounds
        +-alpha_max [m/s^2] (UGV) or +-omega_max [rad/s] (UAV); float32."""
        bound = 1.0 if self.normalize_actions else self.scale[group]
        return spaces.Box(-bound, bound, (ACTION_DIM[group],), np.float32)

    def observation_space(self, group: str) -> spaces.Box:
        """One agent's observation Box: the observation hook's, cast to ``observation_dtype``
        (the values :meth:`api_observations` returns lie in it)."""
        box, dt = self.observation_fn.spaces(self.config)[group], self.observation_dtype
        return spaces.Box(box.low.astype(dt), box.high.astype(dt), dtype=dt)


def _check_spaces_fixed(
    hook: Any, config: ReconConfig, boxes: Mapping[str, spaces.Box], conditions: EnvConditions
) -> None:
    """ValueError unless the observation hook's spaces are the same at every latency the
    conditions draw (per-environment conditions share one observation width)."""
    for latency in sorted(set(conditions.distribution.latency)):
        if latency == config.actuation_latency:
            continue
        try:
            other = hook.spaces(config.replace(actuation_latency=latency))
        except ValueError as exc:
            raise ValueError(f"conditions: latency {latency}: {exc}") from None
        for g, box in boxes.items():
            if other[g].shape != box.shape or not (
                np.array_equal(other[g].low, box.low) and np.array_equal(other[g].high, box.high)
            ):
                raise ValueError(
                    f"conditions: the {g} observation space changes with the latency "
                    f"({config.actuation_latency} -> {latency}); per-environment conditions "
                    "need one space for every latency (e.g. the delay-aware hooks)"
                )
