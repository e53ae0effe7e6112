"""Compiled kernels: the one implementation of docs/model.md's equations (numba).

Every equation is written once, as a scalar function compiled by numba
(:mod:`recon_env.sim.kernels.equations`; which function holds which equation is listed in
:data:`recon_env.sim.equation_table.EQUATIONS`), and used by the batched kernels: the core's step
(:mod:`~recon_env.sim.kernels.step`: M1-M3, M8, M9, the plants and the fault models of
docs/faults.md), the on-board observations and the reference controllers (M4-M7, M10-M16)
acting from an observation row or straight from the state (:mod:`~recon_env.sim.kernels.rows`),
the reward terms and the fused outputs of a step (:mod:`~recon_env.sim.kernels.outputs`). The
numpy-facing functions of :mod:`recon_env.sim.core`, :mod:`recon_env.task.controllers` and
``baselines`` are thin wrappers over the same kernels (:mod:`~recon_env.sim.kernels.maps`), so a
policy acting from an observation and the core's autopilot run the same machine code.

How they are compiled and cached, and :class:`Kernel` (a serial and a parallel build from one
source, chosen by batch size): :mod:`recon_env.sim.kernels.compile`. The kernel data model
(the packed parameters ``P``, ``I``, the output switches ``O``, the observation rows and the
state tables, each declared once): :mod:`recon_env.sim.kernels.params`.

Shapes: B environments, N UGVs, M UAVs, S neighbour slots per UGV, J = M - 1 other UAVs.
Neighbour tables are slot-based: entry 0 of a UGV's table is its own, entry 1 + q the one of
its q-th neighbour (neighbours in increasing index order). Graph arrays have a leading axis of
length G, 1 for a graph fixed by the configuration (shared by all environments) or B.
This package re-exports the names of its modules (``from recon_env import kernels as kn``).
"""

from recon_env.sim.kernels.compile import (  # noqa: F401
    CACHE_DIR,
    PARALLEL_MIN_BATCH,
    CompileClock,
    Kernel,
    check_scratch,
    choose_cache_dir,
    compile_clock,
    graph_index,
    jit,
    jit_inline,
    scratch_rows,
    structure,
)
from recon_env.sim.kernels.equations import (  # noqa: F401
    DEN_EPS,
    age1,
    avoidance1,
    centroid_step1,
    channel_next1,
    collision_imminent1,
    compensate1,
    compensate2,
    in_force1,
    jammed1,
    packet_lost1,
    pair_force,
    splitmix_uniform,
    tdma_sender,
    tdma_write,
    tracking_rate1,
    uav_alive1,
    uav_centroid,
    uav_plant1,
    uav_rate1,
    ugv_accel,
    ugv_accel_finish,
    ugv_alive1,
    ugv_centroid_next,
    ugv_pair_term,
    ugv_plant1,
    wrap_angle1,
)
from recon_env.sim.kernels.maps import (  # noqa: F401
    all_finite,
    avoidance_map,
    clip_cast,
    compensate_map,
    count_nonfinite,
    imminent_map,
    pair_forces_map,
    plant_map,
    prepare_kernel,
    tracking_map,
    uav_rate_map,
    ugv_accel_map,
    uniform_map,
    wrap_map,
)
from recon_env.sim.kernels.outputs import (  # noqa: F401
    clip_row,
    nearest1,
    outputs_scratch,
    outputs_scratch_array,
    team_mean_velocity,
    team_outputs_kernel,
    uav_orbit_reward1,
    uav_orbit_reward_kernel,
    uav_radial_rate1,
    uav_shaped_reward1,
    uav_shaped_reward_kernel,
    uav_terms1,
    uav_terms_kernel,
    ugv_flock_reward1,
    ugv_flock_reward_kernel,
    ugv_terms1,
    ugv_terms_kernel,
)
from recon_env.sim.kernels.params import (  # noqa: F401
    BODY_OWN,
    BODY_SLOT,
    COMPILED_OBSERVATIONS,
    COMPILED_REWARDS,
    FLOAT_PARAMS,
    INT_PARAMS,
    N_FLOAT_PARAMS,
    N_INT_PARAMS,
    N_OUTPUT_FLAGS,
    NEXT_SUFFIX,
    OUTPUT_FLAGS,
    SHAPED_REWARD_PARAMS,
    SHAPED_W,
    STRUCTURE_NAMES,
    STRUCTURES,
    TABLE_NAMES,
    TABLES,
    UAV_BODY,
    UAV_BODY_OWN,
    UAV_BODY_SLOT,
    UAV_OBS,
    UAV_OWN,
    UAV_REWARD_PARAMS,
    UAV_W,
    UGV_OBS,
    UGV_OWN,
    UGV_REWARD_PARAMS,
    UGV_W,
    Actions,
    Centroids,
    Conditions,
    FaultState,
    Graph,
    I,
    Layout,
    O,
    ObsField,
    P,
    Param,
    SlotTables,
    StepNext,
    Structure,
    Table,
    UAVPlant,
    UAVScratch,
    UAVSensing,
    UAVTables,
    UGVState,
    check_structures,
    pack_params,
    state_block,
    uav_offsets,
    ugv_offsets,
)
from recon_env.sim.kernels.rows import (  # noqa: F401
    headings_cs,
    sensed_views,
    sensed_width,
    uav_body_kernel,
    uav_body_row,
    uav_obs_kernel,
    uav_rate_obs_kernel,
    uav_rate_row,
    uav_rate_state,
    uav_reference_kernel,
    uav_row,
    uav_scratch_in,
    uav_scratch_width,
    uav_sense,
    ugv_accel_obs_kernel,
    ugv_accel_row,
    ugv_accel_state,
    ugv_obs_kernel,
    ugv_reference_kernel,
    ugv_row,
)
from recon_env.sim.kernels.step import (  # noqa: F401
    advance_kernel,
    broadcast_env,
    broadcast_kernel,
    neighbour_slots,
    step_env,
)
