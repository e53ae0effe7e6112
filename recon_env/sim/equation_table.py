"""Where each equation lives: label -> compiled function -> numpy wrapper -> tests.

:data:`EQUATIONS` lists every labelled equation of the model specification (M1-M14, M16; the
specification has no M15) and of the fault models (F1-F6, ``docs/faults.md``), plus the two
plants, which the specification writes without a label. For each: the compiled function
that holds its arithmetic (the one implementation, :mod:`recon_env.sim.kernels.equations` unless
noted), the numpy-facing wrapper that applies it to arrays of any leading shape (None where
the equation only runs inside the core's step) and the pytest node ids of the tests that
check it. Paths are dotted import paths (``module.attribute``), resolved by
:func:`resolve`; ``tests/test_kernels.py`` checks that every function and test exists.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

_EQ = "recon_env.sim.kernels.equations."
_UGV_TESTS = "tests/test_ugv.py::"
_UAV_TESTS = "tests/test_uav.py::"
_FAULT_TESTS = "tests/test_faults.py::"


@dataclass(frozen=True)
class Equation:
    """One equation: ``label`` ("M1", "F2", ...), a short ``title``, the dotted paths of its
    compiled ``kernel`` and numpy ``wrapper`` (or None), and the pytest node ids of ``tests``."""

    label: str
    title: str
    kernel: str
    wrapper: str | None
    tests: tuple[str, ...]


EQUATIONS: tuple[Equation, ...] = (
    Equation(
        "M1", "TDMA round robin: s(k) = order[k mod N] broadcasts (the table write: "
        "tdma_write)", _EQ + "tdma_sender", None,
        (_UGV_TESTS + "test_tdma_sender_stamps_and_ages",
         _UGV_TESTS + "test_tables_are_per_receiver_on_a_sparse_graph",
         "tests/test_kernels.py::test_named_equations_hand_cases"),
    ),
    Equation(
        "M2", "Age of a table entry: tau_ij(k) = k - sigma_ij", _EQ + "age1",
        "recon_env.sim.core.UGVView.age",
        (_UGV_TESTS + "test_tdma_sender_stamps_and_ages",
         "tests/test_consensus.py::test_tdma_ages"),
    ),
    Equation(
        "M3", "Delay compensation: r^ = r~ + tau T u~, c^ = c~ + tau T u~", _EQ + "compensate1",
        "recon_env.sim.core.compensate",
        (_UGV_TESTS + "test_delay_compensation_is_exact_for_constant_velocities",
         "tests/test_kernels.py::test_named_equations_hand_cases"),
    ),
    Equation(
        "M4", "Velocity alignment: u_bar_i = (u~_ii + sum_j u~_ij) / (1 + n_i)",
        _EQ + "ugv_accel_finish", "baselines.ugv.ugv_reference_accel",
        (_UGV_TESTS + "test_controller_hand_computed_pair",
         _UGV_TESTS + "test_controller_matches_per_agent_oracle"),
    ),
    Equation(
        "M5", "Pair force: f_ij = 2a (rho_ij - r_d + kappa T e_ij . v_ij) e_ij",
        _EQ + "pair_force", "baselines.ugv.ugv_pair_forces",
        (_UGV_TESTS + "test_controller_hand_computed_pair",
         _UGV_TESTS + "test_pair_forces_antisymmetric_under_broadcast",
         _UGV_TESTS + "test_coincident_ugvs_produce_no_nan"),
    ),
    Equation(
        "M6", "Total force: f_i = -T sum_j f_ij", _EQ + "ugv_accel",
        "baselines.ugv.ugv_reference_accel",
        (_UGV_TESTS + "test_controller_hand_computed_pair",
         _UGV_TESTS + "test_controller_matches_per_agent_oracle"),
    ),
    Equation(
        "M7", "Reference action: alpha_i = (u_bar_i + f_i - u_i(k)) / T",
        _EQ + "ugv_accel_finish", "baselines.ugv.ugv_reference_accel",
        (_UGV_TESTS + "test_reference_velocity_update_is_u_bar_plus_f",
         "tests/test_consensus.py::test_worked_example_n3_complete"),
    ),
    Equation(
        "M8", "Centroid estimator: c_i(k+1) = (c^_ii + sum_j c^_ij) / (1 + n_i) + T u_i(k)",
        _EQ + "centroid_step1", None,
        (_UGV_TESTS + "test_centroid_estimator_against_oracle",
         "tests/test_kernels.py::test_named_equations_hand_cases"),
    ),
    Equation(
        "M9", "Centroid seen by the UAVs: c_hat = mean_j c^_j", _EQ + "uav_centroid", None,
        (_UAV_TESTS + "test_uav_centroid_is_mean_of_compensated_uav_table",
         "tests/test_kernels.py::test_named_equations_hand_cases"),
    ),
    Equation(
        "M10", "Tracking terms: delta, r, r_dot, beta_hat (k-1 = k at k = 0)",
        _EQ + "tracking_rate1", "baselines.uav.tracking_rate",
        (_UAV_TESTS + "test_tracking_rate_hand_computed_general_case",
         _UAV_TESTS + "test_m10_first_step_uses_current_values_then_memory"),
    ),
    Equation(
        "M11", "Feedback-linearizing rate Omega, guarded denominator", _EQ + "tracking_rate1",
        "baselines.uav.tracking_rate",
        (_UAV_TESTS + "test_tracking_rate_on_orbit_is_v_over_d",
         _UAV_TESTS + "test_m11_guard",
         _UAV_TESTS + "test_m11_guard_replaces_small_denominators_exactly"),
    ),
    Equation(
        "M12", "omega_trk = clip(Omega, -omega_max, omega_max)", _EQ + "tracking_rate1",
        "baselines.uav.tracking_rate",
        (_UAV_TESTS + "test_tracking_rate_hand_computed_general_case",),
    ),
    Equation(
        "M13", "Gyroscopic avoidance: omega_ca = omega_max sgn(S_m)", _EQ + "avoidance1",
        "recon_env.policies.shield.avoidance",
        (_UAV_TESTS + "test_m13_head_on_both_turn_apart",
         _UAV_TESTS + "test_m13_sign_follows_cross_product",
         _UAV_TESTS + "test_m13_distance_trigger_and_range"),
    ),
    Equation(
        "M14", "Switching: omega_ca while A_m is non-empty, else omega_trk", _EQ + "uav_rate1",
        "baselines.uav.uav_reference_rate",
        (_UAV_TESTS + "test_m14_switching_in_the_closed_loop",),
    ),
    Equation(
        "M16", "Collision imminent: closest point of approach within tau_h and d_safe",
        _EQ + "collision_imminent1", "baselines.uav.collision_imminent",
        (_UAV_TESTS + "test_m16_closest_point_of_approach",),
    ),
    Equation(
        "UGV plant", "r(k+1) = r + T u, u(k+1) = u + T clip(alpha)", _EQ + "ugv_plant1", None,
        (_UGV_TESTS + "test_plant_clips_acceleration_per_axis",
         "tests/test_kernels.py::test_named_equations_hand_cases"),
    ),
    Equation(
        "UAV plant", "Exact unicycle step for a rate held over a step", _EQ + "uav_plant1",
        "recon_env.sim.core.uav_plant",
        (_UAV_TESTS + "test_plant_constant_rate_is_the_closed_form_circle",
         _UAV_TESTS + "test_plant_matches_high_accuracy_ode_for_piecewise_constant_rates",
         _UAV_TESTS + "test_plant_straight_line_limit_is_stable",
         _UAV_TESTS + "test_plant_clips_rate_and_latency_delays_it"),
    ),
    Equation(
        "F1", "Packet loss: lost iff U_0(k) < p_k", _EQ + "packet_lost1",
        "recon_env.sim.core.counter_uniform",
        (_FAULT_TESTS + "test_counter_uniform_is_uniform_and_pure",
         _FAULT_TESTS + "test_packet_loss_rate_and_ages_beyond_cycle"),
    ),
    Equation(
        "F2", "Burst loss: Gilbert-Elliott channel", _EQ + "channel_next1", None,
        (_FAULT_TESTS + "test_gilbert_elliott_channel_statistics",),
    ),
    Equation(
        "F3", "Jammed slot: every broadcast of UGV j is lost", _EQ + "jammed1",
        None, (_FAULT_TESTS + "test_jammed_slot_never_arrives",
               "tests/test_kernels.py::test_fault_equations_hand_cases"),
    ),
    Equation(
        "F4", "UGV failure: silent and standing still from step f", _EQ + "ugv_alive1", None,
        (_FAULT_TESTS + "test_failed_ugv_stops_and_falls_silent",
         "tests/test_kernels.py::test_fault_equations_hand_cases"),
    ),
    Equation(
        "F5", "Forgetting: neighbours in force have tau_ij <= T_f", _EQ + "in_force1", None,
        (_FAULT_TESTS + "test_forgetting_drops_stale_neighbours",
         "tests/test_kernels.py::test_fault_equations_hand_cases"),
    ),
    Equation(
        "F6", "Lost UAV: frozen and no longer sensed from step f", _EQ + "uav_alive1", None,
        (_FAULT_TESTS + "test_lost_uav_is_frozen_and_not_sensed",
         "tests/test_kernels.py::test_fault_equations_hand_cases"),
    ),
)  # fmt: skip


def resolve(path: str) -> Any:
    """The object a dotted path of :data:`EQUATIONS` names (the longest importable module
    prefix, then attributes)."""
    parts = path.split(".")
    for n in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:n]))
        except ImportError:
            continue
        for name in parts[n:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(f"no importable module in {path!r}")
