"""The kernel data model: one declaration per layout, everything else derived from it.

Three kinds of layout cross the boundary between Python and the compiled kernels, and one
lives inside them, each declared once here:

- **Packed parameters** (:data:`FLOAT_PARAMS`, :data:`INT_PARAMS`): the configuration as the
  kernels read it, one :class:`Param` each, named as the :class:`recon_env.sim.config.ReconConfig`
  field it packs. The kernels index the packed vectors by name through the derived index
  tuples :data:`P` (floats, ``prm[P.T]``) and :data:`I` (integer flags, ``ip[I.has_faults]``);
  :func:`pack_params` (``recon_env.sim.core.kernel_params``) fills them from a configuration by the
  same declaration. The step kernels take them with a leading axis G (``ReconCore.env_prm`` /
  ``env_ip``): G = B rows, one per environment, when the conditions (the latency and the
  fault models, :data:`recon_env.sim.conditions.CONDITION_FIELDS`) vary inside a batch, else
  G = 1; the other kernels take the batch's 1-D vectors (they read none of the conditions).
  The switches of the fused outputs of a step (:data:`O`, :data:`OUTPUT_FLAGS`) and the
  reward weights of the built-in reward hooks (:data:`UAV_REWARD_PARAMS`, ...; indices
  :data:`UAV_W`, :data:`SHAPED_W`, :data:`UGV_W`) are declared the same way.
- **Observation rows** (:data:`UGV_OBS`, :data:`UAV_OBS`, :data:`UAV_BODY`): one
  :class:`Layout` of :class:`ObsField` each (name, width, own or per slot, unit, meaning);
  the row writers of :mod:`recon_env.sim.kernels.rows` write the own part at the derived named
  offsets (``row[UGV_OWN.cen + 1]``) and the slots at :func:`ugv_offsets` /
  :func:`uav_offsets` (derived from the same declaration); :mod:`recon_env.task.observations`
  derives the name -> slice maps, the widths and the bounds from it.
- **State tables** (:data:`TABLES`): the arrays of :class:`recon_env.sim.core.ReconCore` a kernel
  may take, by the name the core holds them under. A batched kernel names its state
  parameters exactly so (:class:`recon_env.sim.kernels.compile.Kernel` finds them, one block of
  consecutive parameters, and refuses a kernel whose tables are split or whose name is taken
  by an input); the core hands each kernel its tables by those names
  (``ReconCore.KERNEL_ARGS`` is read off the kernels' signatures), so the order of a
  kernel's parameters is its own business and a parameter cannot receive another table.

- **Named structures** (:data:`STRUCTURES`): inside a kernel the arrays travel in a few
  namedtuples (the UGV state :data:`UGVState`, the neighbour tables :data:`SlotTables`, the
  graph :data:`Graph`, the UAV plant :data:`UAVPlant`, the UAVs' table :data:`UAVTables`, the
  fault state :data:`FaultState`, the packed configuration :data:`Conditions`, the actions,
  the step-(k+1) arrays :data:`StepNext`, the centroids; for the rows and outputs
  :data:`UAVSensing` and the autopilot's scratch), each field a table under its
  :data:`TABLES` name (``faults.ugv_fail_at[b]``), so that no helper takes more than about
  eight arguments. The kernels' own parameters stay flat (numba's dispatcher types a
  namedtuple argument on every call: an earlier form that passed them in measured 44 us a
  call against 20 us for 28 flat arrays at B = 1); a kernel builds each structure from its
  parameters of the fields' names, in the declared order (:func:`check_structures` refuses
  anything else at import, so two arrays cannot be swapped on the way in), inside its
  ``prange`` body
  (:func:`recon_env.sim.kernels.compile.structure`: numba's parallel build then keeps the
  writes through it).

A new gain or fault model is one entry in :data:`FLOAT_PARAMS` or :data:`INT_PARAMS` (and in
:data:`TABLES` and :data:`FaultState` if it draws a per-environment state), its scalar
function in :mod:`recon_env.sim.kernels.equations`, its line in
:data:`recon_env.sim.equation_table.EQUATIONS`, its test and its entry in docs/model.md.
"""

from __future__ import annotations

import ast
import inspect
import textwrap
from collections import namedtuple
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from recon_env.sim.kernels.compile import jit, structure


# ---------------------------------------------------------------------- packed parameters
def _never(value: Any) -> int:
    """An optional index packed as an int: -1 for None."""
    return -1 if value is None else int(value)


class Param(NamedTuple):
    """One packed parameter: ``name`` (the configuration field it packs, or a derived flag),
    ``meaning``, and ``pack`` (configuration -> value; default the field itself)."""

    name: str
    meaning: str
    pack: Callable[[Any], Any] | None = None

    def value(self, config: Any) -> Any:
        return getattr(config, self.name) if self.pack is None else self.pack(config)


FLOAT_PARAMS: tuple[Param, ...] = (
    Param("T", "sampling period [s]"),
    Param("V", "UAV airspeed [m/s]"),
    Param("q", "orbit-tracking gain of M11"),
    Param("a", "pair-force gain of M5"),
    Param("r_d", "desired UGV spacing of M5 [m]"),
    Param("kappa", "damping weight of M5"),
    Param("alpha_max", "UGV acceleration bound [m/s^2]"),
    Param("omega_max", "UAV turn-rate bound [rad/s]"),
    Param("R_c", "UAV sensing radius (M13) [m]"),
    Param("tau_h", "horizon of the closest point of approach (M16) [s]"),
    Param("d_safe", "safe distance of M16 [m]"),
    Param("packet_loss", "F1: loss probability of a packet in the good channel state"),
    Param("burst_loss", "F2: loss probability in the bad channel state"),
    Param("burst_p_enter", "F2: probability of entering the bad state per step"),
    Param("burst_p_exit", "F2: probability of leaving the bad state per step"),
)
INT_PARAMS: tuple[Param, ...] = (
    Param("delay_compensation", "M3 on (1) or off (0)", lambda c: int(c.delay_compensation)),
    Param("own_current", "own_state='current' (1) or 'broadcast' (0)",
          lambda c: int(c.own_state == "current")),
    Param("actuation_latency", "steps between choosing and flying a UAV rate"),
    Param("cpa", "avoidance_trigger='cpa' (1, M16) or 'distance' (0)",
          lambda c: int(c.avoidance_trigger == "cpa")),
    Param("has_faults", "some fault model F1-F6 is on", lambda c: int(c.has_faults)),
    Param("ugv_failure", "F4: the UGV that fails (-1: none)", lambda c: _never(c.ugv_failure)),
    Param("uav_lost", "F6: the UAV that is lost (-1: none)", lambda c: _never(c.uav_lost)),
    Param("jammed_ugv", "F3: the UGV whose slot is jammed (-1: none)",
          lambda c: _never(c.jammed_ugv)),
    Param("forget", "F5 on (forget_after is set)", lambda c: int(c.forget_after is not None)),
    Param("forget_after", "F5: the largest age of a neighbour in force [steps] (0: off)",
          lambda c: c.forget_after or 0),
)  # fmt: skip


def index_of(names: tuple[str, ...], typename: str) -> Any:
    """A namedtuple ``typename`` whose field ``name`` is the index of ``name`` in ``names``
    (numba reads it as a constant: ``prm[P.T]`` compiles to ``prm[0]``)."""
    return namedtuple(typename, names)(*range(len(names)))


#: prm[P.<name>]: the float parameters; ip[I.<name>]: the integer flags.
P = index_of(tuple(p.name for p in FLOAT_PARAMS), "FloatParams")
I = index_of(tuple(p.name for p in INT_PARAMS), "IntParams")
N_FLOAT_PARAMS, N_INT_PARAMS = len(FLOAT_PARAMS), len(INT_PARAMS)


def pack_params(config: Any) -> tuple[np.ndarray, np.ndarray]:
    """The configuration packed for the kernels: (float parameters (N_FLOAT_PARAMS,),
    integer flags (N_INT_PARAMS,) int64), by :data:`FLOAT_PARAMS` / :data:`INT_PARAMS`."""
    prm = np.array([float(p.value(config)) for p in FLOAT_PARAMS])
    ip = np.array([int(p.value(config)) for p in INT_PARAMS], dtype=np.int64)
    return prm, ip


#: Switches of the fused outputs of a step (recon_env.sim.kernels.outputs.team_outputs_kernel), set
#: by recon_env.task.team.BatchedTeam: the UGV autopilot, the UGV / UAV observations, the UGV / UAV
#: built-in rewards; uav_body: the UAV observations are the body-frame features
#: (:data:`UAV_BODY`); uav_shaped: the UAV reward is the shaped one (uav_shaped_reward1).
OUTPUT_FLAGS = (
    "ugv_autopilot", "ugv_obs", "uav_obs", "ugv_reward", "uav_reward", "uav_body", "uav_shaped",
)  # fmt: skip
O = index_of(OUTPUT_FLAGS, "OutputFlags")
N_OUTPUT_FLAGS = len(OUTPUT_FLAGS)

# Reward weights packed for the kernels (recon_env.task.hooks): UAVOrbitReward, UGVFlockReward,
# ShapedUAVReward; w[UAV_W.w_radius] etc. in the reward functions.
UAV_REWARD_PARAMS = ("w_radius", "w_near_miss", "near_miss_radius", "w_collision",
                     "collision_radius", "w_effort")  # fmt: skip
UGV_REWARD_PARAMS = ("w_velocity", "w_distance", "w_collision", "collision_radius")
SHAPED_REWARD_PARAMS = ("w_radius", "radius_clip", "w_rate", "w_on_orbit", "w_near_miss",
                        "w_collision", "w_effort", "w_proximity", "proximity_radius",
                        "near_miss_radius", "collision_radius", "on_orbit_tolerance")  # fmt: skip
UAV_W = index_of(UAV_REWARD_PARAMS, "UAVRewardWeights")
UGV_W = index_of(UGV_REWARD_PARAMS, "UGVRewardWeights")
SHAPED_W = index_of(SHAPED_REWARD_PARAMS, "ShapedRewardWeights")


# ---------------------------------------------------------------------- observation rows
class ObsField(NamedTuple):
    """One field of an observation row: ``name``, ``width`` (values per instance), ``kind``
    ("own": once; "slot": once per slot), ``unit``, ``meaning`` and ``bound`` (the kind of
    bound :func:`recon_env.task.observations.bounds` gives it: "pos", "vel", "age", "unit" for
    [-1, 1], "mask" for [0, 1], "radius", "speed", or "" where its layout says)."""

    name: str
    width: int
    kind: str
    unit: str
    meaning: str
    bound: str = "pos"


class Layout:
    """An observation row: its own fields first, then its slot fields. ``blocked`` slots
    (the default observations) hold each slot field for all slots together (``nbr_pos`` of
    every slot, then ``nbr_vel`` of every slot, ...); interleaved ones (the body frame) one
    record of all slot fields per slot.

    ``own``: a namedtuple of the own fields' offsets (``UGV_OWN.cen == 2``); ``own_width``;
    ``slot``: a namedtuple of the slot fields' offsets in units of slots when blocked (the
    field starts at ``own_width + slot.<name> * S``), in values inside a slot record when
    interleaved; ``slot_width``: the values of one slot."""

    def __init__(self, name: str, fields: tuple[ObsField, ...], *, blocked: bool = True) -> None:
        kinds = {f.kind for f in fields}
        if not kinds <= {"own", "slot"}:
            raise ValueError(f"{name}: field kinds must be 'own' or 'slot', got {kinds}")
        order = [f.kind for f in fields]
        if order != sorted(order):  # "own" < "slot"
            raise ValueError(f"{name}: the own fields come before the slot fields")
        names = [f.name for f in fields]
        if len(set(names)) != len(names):
            raise ValueError(f"{name}: a field name is used twice in {names}")
        self.name, self.fields, self.blocked = name, fields, blocked
        own = [f for f in fields if f.kind == "own"]
        slot = [f for f in fields if f.kind == "slot"]
        starts = np.cumsum([0] + [f.width for f in own]).tolist()
        self.own = index_of(tuple(f.name for f in own), name + "Own")._make(starts[:-1])
        self.own_width = int(starts[-1])
        starts = np.cumsum([0] + [f.width for f in slot]).tolist()
        self.slot = index_of(tuple(f.name for f in slot), name + "Slot")._make(starts[:-1])
        self.slot_width = int(starts[-1])

    def dim(self, slots: int) -> int:
        """The row's width with ``slots`` slots."""
        return self.own_width + self.slot_width * slots

    def slices(self, slots: int) -> dict[str, slice]:
        """Name -> slice of the row (a blocked slot field: all its slots; an interleaved
        one: its values in the first slot)."""
        out = {
            f.name: slice(o, o + f.width) for f, o in zip(self.own_fields, self.own, strict=True)
        }
        for f, o in zip(self.slot_fields, self.slot, strict=True):
            if self.blocked:
                start = self.own_width + o * slots
                out[f.name] = slice(start, start + f.width * slots)
            else:
                out[f.name] = slice(self.own_width + o, self.own_width + o + f.width)
        return out

    @property
    def own_fields(self) -> tuple[ObsField, ...]:
        return tuple(f for f in self.fields if f.kind == "own")

    @property
    def slot_fields(self) -> tuple[ObsField, ...]:
        return tuple(f for f in self.fields if f.kind == "slot")


_OBS = ObsField
#: UGV i, S neighbour slots (the q-th neighbour of i in A in slot q); see
# recon_env.task.observations.
UGV_OBS = Layout("UGVObs", (
    _OBS("vel", 2, "own", "m/s", "u_i(k), own current velocity", "vel"),
    _OBS("cen", 2, "own", "m", "c_i(k) - r_i(k), own centroid estimate (M8)"),
    _OBS("own_pos", 2, "own", "m", "r~_ii - r_i(k), own table entry (0 if own_state=current)"),
    _OBS("own_vel", 2, "own", "m/s", "u~_ii, own table entry (u_i(k) if own_state=current)",
         "vel"),
    _OBS("own_age", 1, "own", "steps", "tau_ii, age of the own entry (M2)", "age"),
    _OBS("nbr_pos", 2, "slot", "m", "r~_ij - r_i(k), delayed neighbour position"),
    _OBS("nbr_vel", 2, "slot", "m/s", "u~_ij, delayed neighbour velocity", "vel"),
    _OBS("nbr_cen", 2, "slot", "m", "c~_ij - r_i(k), delayed neighbour centroid estimate"),
    _OBS("nbr_age", 1, "slot", "steps", "tau_ij (M2)", "age"),
    _OBS("nbr_mask", 1, "slot", "-", "1 if the slot's j is a neighbour in force (j in N_i)",
         "mask"),
))  # fmt: skip
#: UAV m, J = M - 1 slots (the other UAVs in index order).
UAV_OBS = Layout("UAVObs", (
    _OBS("delta", 2, "own", "m", "p_m(k) - c_hat(k) (M10)"),
    _OBS("delta_prev", 2, "own", "m", "p_m(k-1) - c_hat(k-1) (M10; k = 0: the k = 0 value)"),
    _OBS("heading", 2, "own", "-", "cos theta_m, sin theta_m", "unit"),
    _OBS("dc", 2, "own", "m", "c_hat(k) - c_hat(k-1) (M10)"),
    _OBS("radius", 1, "own", "m", "d_m, desired orbit radius", "radius"),
    _OBS("other_pos", 2, "slot", "m", "p_j - p_m (mu_mj of M13)"),
    _OBS("other_vel", 2, "slot", "m/s", "u_j = V (cos theta_j, sin theta_j)", "speed"),
    _OBS("other_mask", 1, "slot", "-", "1 if ||p_j - p_m|| <= R_c (sensed), else 0", "mask"),
))  # fmt: skip
#: The body-frame UAV features (recon_env.task.body_frame, "uav_body"): one record per other UAV.
UAV_BODY = Layout("UAVBody", (
    _OBS("radius_error", 1, "own", "m", "||delta|| - d", ""),
    _OBS("radius_error_fine", 1, "own", "-", "tanh((||delta|| - d) / 0.1)", ""),
    _OBS("radius", 1, "own", "m", "d", ""),
    _OBS("bearing_h", 1, "own", "-", "u . h, u = -delta / ||delta||", ""),
    _OBS("bearing_eta", 1, "own", "-", "u . eta", ""),
    _OBS("radial_rate", 1, "own", "-", "(||delta|| - ||delta_prev||) / (V T)", ""),
    _OBS("dc_h", 1, "own", "-", "(c_hat(k) - c_hat(k-1)) . h / (V T)", ""),
    _OBS("dc_eta", 1, "own", "-", "(c_hat(k) - c_hat(k-1)) . eta / (V T)", ""),
    _OBS("rel_pos", 2, "slot", "m", "p_j - p_m in body axes", ""),
    _OBS("rel_vel", 2, "slot", "-", "(u_j - u_m) in body axes / V", ""),
    _OBS("distance", 1, "slot", "m", "||p_j - p_m||", ""),
    _OBS("mask", 1, "slot", "-", "sensed (R_c)", ""),
), blocked=False)  # fmt: skip

# What the kernels read: the offsets as constants (numba freezes module globals).
UGV_OWN, UGV_SLOT = UGV_OBS.own, UGV_OBS.slot
UGV_OWN_WIDTH, UGV_SLOT_WIDTH = UGV_OBS.own_width, UGV_OBS.slot_width
UAV_OWN, UAV_SLOT = UAV_OBS.own, UAV_OBS.slot
UAV_OWN_WIDTH, UAV_SLOT_WIDTH = UAV_OBS.own_width, UAV_OBS.slot_width
BODY_OWN, BODY_SLOT = UAV_BODY.own, UAV_BODY.slot
UAV_BODY_OWN, UAV_BODY_SLOT = UAV_BODY.own_width, UAV_BODY.slot_width


@jit
def ugv_offsets(S):
    """(nbr_pos, nbr_vel, nbr_cen, nbr_age, nbr_mask, D) offsets of a UGV row with S slots
    (:data:`UGV_OBS`)."""
    o = UGV_OWN_WIDTH
    return (
        o + UGV_SLOT.nbr_pos * S, o + UGV_SLOT.nbr_vel * S, o + UGV_SLOT.nbr_cen * S,
        o + UGV_SLOT.nbr_age * S, o + UGV_SLOT.nbr_mask * S, o + UGV_SLOT_WIDTH * S,
    )  # fmt: skip


@jit
def uav_offsets(J):
    """(other_pos, other_vel, other_mask, D) offsets of a UAV row with J other UAVs
    (:data:`UAV_OBS`)."""
    o = UAV_OWN_WIDTH
    return (
        o + UAV_SLOT.other_pos * J, o + UAV_SLOT.other_vel * J, o + UAV_SLOT.other_mask * J,
        o + UAV_SLOT_WIDTH * J,
    )  # fmt: skip


# ---------------------------------------------------------------------- state tables
class Table(NamedTuple):
    """An array of :class:`recon_env.sim.core.ReconCore` that kernels take: ``name`` (the core's
    attribute and every kernel's parameter), ``shape`` (B environments, N UGVs, M UAVs, S
    slots, G graph or condition rows, W latency width), ``dtype`` and ``meaning``."""

    name: str
    shape: str
    dtype: str
    meaning: str


TABLES: tuple[Table, ...] = (
    Table("k", "(B,)", "int64", "the step of each environment"),
    Table("ugv_pos", "(B, N, 2)", "float64", "r_i(k) [m]"),
    Table("ugv_vel", "(B, N, 2)", "float64", "u_i(k) [m/s]"),
    Table("ugv_cen", "(B, N, 2)", "float64", "c_i(k), the centroid estimates (M8) [m]"),
    Table("slot_pos", "(B, N, S + 1, 2)", "float64", "r~: own entry, then one per slot [m]"),
    Table("slot_vel", "(B, N, S + 1, 2)", "float64", "u~ [m/s]"),
    Table("slot_cen", "(B, N, S + 1, 2)", "float64", "c~ [m]"),
    Table("slot_stamp", "(B, N, S + 1)", "int64", "sigma, the step of each entry (M2)"),
    Table("in_force", "(B, N, S)", "bool", "the neighbour slots in force (F5)"),
    Table("nbr", "(G, N, S)", "int64", "the neighbour of each slot (-1: none)"),
    Table("rev", "(G, N, S)", "int64", "the slot of i in nbr[j] (-1: none)"),
    Table("deg", "(G, N)", "int64", "n_i, the degrees"),
    Table("order", "(N,)", "int64", "the TDMA order (M1)"),
    Table("uav_pos", "(B, M, 2)", "float64", "p_m(k) [m]"),
    Table("uav_prev_pos", "(B, M, 2)", "float64", "p_m(k-1) [m]"),
    Table("uav_heading", "(B, M)", "float64", "theta_m(k) [rad]"),
    Table("chat", "(B, 2)", "float64", "c_hat(k) (M9) [m]"),
    Table("prev_chat", "(B, 2)", "float64", "c_hat(k-1) as the UAVs see it (M10) [m]"),
    Table("uav_prev_chat", "(B, 2)", "float64", "c_hat of the step before [m]"),
    Table("d", "(M,)", "float64", "d_m, the orbit radii [m]"),
    Table("uav_alive", "(B, M)", "bool", "F6: not lost"),
    Table("uav_tab_vel", "(B, N, 2)", "float64", "the UAVs' table of UGV velocities [m/s]"),
    Table("uav_tab_cen", "(B, N, 2)", "float64", "the UAVs' table of centroid estimates [m]"),
    Table("uav_tab_stamp", "(B, N)", "int64", "the UAVs' table stamps (M2)"),
    Table("uav_pending", "(B, M, W)", "float64", "the rates in flight, oldest first [rad/s]"),
    Table("ugv_alive", "(B, N)", "bool", "F4: not failed"),
    Table("channel_bad", "(B,)", "bool", "F2: the channel is in its bad state"),
    Table("fault_key", "(B,)", "uint64", "F1, F2: the counter-based random key"),
    Table("ugv_fail_at", "(B,)", "int64", "F4: the step the failing UGV fails"),
    Table("uav_lost_at", "(B,)", "int64", "F6: the step the lost UAV is lost"),
    Table("prm", f"({N_FLOAT_PARAMS},)", "float64", "the batch's float parameters (P)"),
    Table("ip", f"({N_INT_PARAMS},)", "int64", "the batch's integer flags (I)"),
    Table("env_prm", f"(G, {N_FLOAT_PARAMS})", "float64", "each environment's parameters"),
    Table("env_ip", f"(G, {N_INT_PARAMS})", "int64", "each environment's integer flags"),
)
TABLE_NAMES = frozenset(t.name for t in TABLES)


# ---------------------------------------------------------------------- named structures
class Structure(NamedTuple):
    """A named structure the batched kernels build from their flat parameters and hand to
    their helpers (``step_env(b, ugv, slots, ...)``, ``ugv.ugv_pos[b, i, 0]``): ``name`` (the
    namedtuple type), ``fields`` (each a table of :data:`TABLES` under its name, another
    structure, or one of the ``inputs``: arrays that are not the core's state) and
    ``meaning``."""

    name: str
    fields: tuple[str, ...]
    meaning: str
    inputs: tuple[str, ...] = ()


STRUCTURES: tuple[Structure, ...] = (
    Structure("UGVState", ("k", "ugv_pos", "ugv_vel", "ugv_cen"),
              "the step and the UGVs' true state at it"),
    Structure("SlotTables", ("slot_pos", "slot_vel", "slot_cen", "slot_stamp", "in_force"),
              "the UGVs' neighbour tables (M1, M2) and the slots in force (F5)"),
    Structure("Graph", ("nbr", "rev", "deg", "order"),
              "the neighbour slots of the graph and the TDMA order (M1)"),
    Structure("UAVPlant", ("uav_pos", "uav_heading", "uav_pending"),
              "the UAVs' plant state and the rates in flight (actuation latency)"),
    Structure("UAVTables", ("uav_tab_vel", "uav_tab_cen", "uav_tab_stamp"),
              "the UAVs' table of the UGVs' packets (M1, M9)"),
    Structure("FaultState", ("ugv_alive", "uav_alive", "channel_bad", "fault_key",
                             "ugv_fail_at", "uav_lost_at"), "the fault models' state (F1-F6)"),
    Structure("Conditions", ("env_prm", "env_ip"),
              "the packed configuration, one row per environment or one for all (G)"),
    Structure("Actions", ("alpha", "omega"), "UGV accelerations (B, N, 2), UAV rates (B, M)",
              inputs=("alpha", "omega")),
    Structure("StepNext", ("ugv", "uav", "channel_bad", "alpha", "omega"),
              "the step-(k+1) arrays a step fills: UGVState, UAVPlant, the F2 channel, the "
              "applied actions", inputs=("ugv", "uav", "alpha", "omega")),
    Structure("Centroids", ("chat", "prev_chat"), "M9's c_hat(k) and the c_hat(k-1) the UAVs "
              "see (M10), (B, 2) each"),
    Structure("UAVSensing", ("uav_pos", "uav_prev_pos", "uav_heading", "chat", "prev_chat",
                             "d", "uav_alive"), "what the UAVs' rows and autopilot read"),
    Structure("UAVScratch", ("cs", "sensed", "mu", "vel", "mask"),
              "the UAV autopilot's scratch arrays (recon_env.sim.kernels.rows.uav_scratch_in)",
              inputs=("cs", "sensed", "mu", "vel", "mask")),
)  # fmt: skip
STRUCTURE_NAMES = frozenset(s.name for s in STRUCTURES)
for _s in STRUCTURES:
    _odd = [f for f in _s.fields if f not in TABLE_NAMES and f not in _s.inputs]
    if _odd:  # pragma: no cover - a declaration error, found at import
        raise TypeError(f"structure {_s.name}: {_odd} are neither tables nor declared inputs")

# The classes, by name (numba reads module globals); a kernel builds them positionally.
UGVState, SlotTables, Graph, UAVPlant, UAVTables, FaultState, Conditions, Actions = (
    structure(s.name, s.fields, __name__) for s in STRUCTURES[:8]
)
StepNext, Centroids, UAVSensing, UAVScratch = (
    structure(s.name, s.fields, __name__) for s in STRUCTURES[8:]
)
_BY_NAME = {s.name: s for s in STRUCTURES}
#: the suffix of a kernel parameter that holds a table's step-(k+1) or output value
NEXT_SUFFIX = "_n"


def _called(func: ast.expr) -> str | None:
    """The name a call calls: ``UGVState(...)`` and ``params.UGVState(...)`` alike."""
    if isinstance(func, ast.Name):
        return func.id
    return func.attr if isinstance(func, ast.Attribute) else None


def check_structures(kernel: Any) -> Any:
    """``kernel`` (a :class:`recon_env.sim.kernels.compile.Kernel` or a function), after
    checking that every structure it builds (``UGVState(k, ugv_pos, ...)``) is given, in the
    order of the declaration (:data:`STRUCTURES`), the parameters named as its fields, or as
    its fields with :data:`NEXT_SUFFIX` (the step-(k+1) arrays), or a structure built in
    place; TypeError naming the kernel,
    the structure and the field otherwise (so a swapped pair of arrays cannot be built)."""
    fn = getattr(kernel, "serial", kernel)  # a Kernel: its source (either build's)
    fn = getattr(fn, "py_func", fn)  # a dispatcher (not under NUMBA_DISABLE_JIT)
    name = getattr(kernel, "__name__", repr(kernel))
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        called = _called(node.func)
        decl = None if called is None else _BY_NAME.get(called)
        if decl is None:
            continue
        if node.keywords or len(node.args) != len(decl.fields):
            raise TypeError(
                f"kernel {name}: {decl.name} takes its {len(decl.fields)} fields "
                f"{decl.fields} positionally, in that order"
            )
        for field, arg in zip(decl.fields, node.args, strict=True):
            if isinstance(arg, ast.Call) and _called(arg.func) in _BY_NAME:
                continue  # a structure built in place (checked as a call of its own)
            given = arg.id if isinstance(arg, ast.Name) else ast.unparse(arg)
            if given not in (field, field + NEXT_SUFFIX):
                raise TypeError(
                    f"kernel {name}: {decl.name}.{field} is given {given!r}; a field takes "
                    f"the parameter of its name ({field!r} or {field + NEXT_SUFFIX!r})"
                )
    return kernel


def state_block(kernel: Any) -> tuple[str, ...]:
    """The state tables a batched kernel takes: its parameters named in :data:`TABLES`, which
    must be consecutive (the caller passes them as one block, by these names: what comes
    before and after is the kernel's own inputs and outputs). TypeError naming the kernel
    and the parameter for a table outside the block, or a table named twice."""
    params = kernel.params
    idx = [n for n, p in enumerate(params) if p in TABLE_NAMES]
    if not idx:
        return ()
    block = params[idx[0] : idx[-1] + 1]
    strays = [p for p in block if p not in TABLE_NAMES]
    if strays:
        raise TypeError(
            f"kernel {kernel.__name__}: the state tables must be consecutive parameters; "
            f"{strays[0]!r} (not a table of recon_env.sim.kernels.params.TABLES) splits them"
        )
    if len(set(block)) != len(block):
        raise TypeError(f"kernel {kernel.__name__}: a state table is named twice in {block}")
    return block


#: What the fused pass (team_outputs_kernel) computes per group, by the names a hook's compiled
#: form uses (recon_env.task.hooks.Compiled): the observation rows and the built-in rewards.
COMPILED_OBSERVATIONS = {"ugv": ("default",), "uav": ("default", "uav_body")}
COMPILED_REWARDS = {"ugv": ("ugv_flock",), "uav": ("uav_orbit", "uav_shaped")}
