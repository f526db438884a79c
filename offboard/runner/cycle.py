"""The typed record of one control cycle, and the flight.csv columns derived from its fields.

Each field names its unit and frame; its `columns` metadata gives its CSV column names (the
in-process study's names of `offboard.records.record.COLUMNS`, then the runner's own). The first CSV
column, `t`, is not a field: it is the time since the scenario started, known only once it has
(negative during a take-off transfer), so `csv_row` takes the scenario start.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from offboard.control.linalg import Vec3
from offboard.runner.phases import PHASE_CODE, Phase

NAN = math.nan
NAN3: Vec3 = (NAN, NAN, NAN)
NAN4 = (NAN, NAN, NAN, NAN)


def _col(*names: str, default: Any = None) -> Any:
    if default is None:
        return field(metadata={"columns": names})
    return field(default=default, metadata={"columns": names})


def _xyz(prefix: str, default: Any = None) -> Any:
    return _col(f"{prefix}x", f"{prefix}y", f"{prefix}z", default=default)


@dataclass(frozen=True, slots=True, kw_only=True)
class CycleRecord:
    """State (scenario frame ENU), reference, command, the setpoint sent and the cycle's timing.

    What an autopilot does not report (the inner loop's torques and estimates) and what a cycle did
    not produce (no command after a bound violation, no compute time for the last cycle) is NaN.
    """

    pos_enu_m: Vec3 = _col("x", "y", "z")
    vel_enu_m_s: Vec3 = _col("vx", "vy", "vz")
    pos_ref_enu_m: Vec3 = _col("x_d", "y_d", "z_d")
    roll_rad: float = _col("roll")  # ZYX Euler angles of body FLU in ENU
    pitch_rad: float = _col("pitch")
    yaw_enu_rad: float = _col("psi")
    yaw_ref_enu_rad: float = _col("psi_d")
    thrust_n: float = _col("U1", default=NAN)
    torque_flu_n_m: Vec3 = _col("U2", "U3", "U4", default=NAN3)
    eta_hat_m_s2: Vec3 = _xyz("eta_p_")
    disturbance_hat_m_s2: Vec3 = _xyz("d_hat_p_")
    eta_hat_attitude_n_m: Vec3 = _xyz("eta_a_", default=NAN3)
    torque_hat_n_m: Vec3 = _xyz("tau_hat_", default=NAN3)
    tilt_limited: float = _col("tilt_limited", default=NAN)  # 1.0 / 0.0, NaN without a command
    phase: Phase = _col("phase")
    t_flight_s: float = _col("t_flight")  # since the flight clock started (vehicle clock)
    t_vehicle_s: float = _col("t_vehicle")  # the vehicle's timestamp of the state
    q_wxyz_ned_frd: tuple[float, float, float, float] = _col(
        "q_ned_frd_w", "q_ned_frd_x", "q_ned_frd_y", "q_ned_frd_z", default=NAN4
    )
    thrust_norm: float = _col("thrust_norm", default=NAN)
    rate_frd_rad_s: Vec3 = _xyz("rate_frd_", default=NAN3)
    age_position_s: float = _col("age_position_s")
    age_attitude_s: float = _col("age_attitude_s")
    compute_s: float = _col("compute_s", default=NAN)  # state in -> setpoint encoded (wall)
    # the simulator's ground truth at the state's receive time, in the frame of pos_enu_m (relative
    # to the take-off point); NaN without one (a real vehicle)
    truth_enu_m: Vec3 = _col("x_true", "y_true", "z_true", default=NAN3)
    # the hover thrust the outer loop has learnt (position.thrust_gain; the assumed one without)
    hover_thrust_norm_hat: float = _col("hover_thrust_hat", default=NAN)
    # with [compensation] or [latency] aware: the state predicted for the instant the command acts, same frame
    pos_predicted_enu_m: Vec3 = _col("x_pred", "y_pred", "z_pred", default=NAN3)
    # the state's age on the vehicle's clock (TIMESYNC: the link's latency included), s; 0 in
    # lockstep; the receive-side age where the vehicle answered no TIMESYNC
    age_s: float = _col("age_s", default=NAN)
    # [latency] aware: the horizon the state was predicted over (its age and the setpoint's delay), s
    horizon_s: float = _col("horizon_s", default=NAN)

    def csv_row(self, scenario_t0_flight_s: float) -> tuple[float, ...]:
        """The values of FLIGHT_COLUMNS; `t` counts from the scenario's start (flight time)."""
        out: list[float] = [self.t_flight_s - scenario_t0_flight_s]
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, Phase):
                out.append(PHASE_CODE[value])
            elif isinstance(value, tuple):
                out.extend(value)
            else:
                out.append(float(value))
        return tuple(out)


FLIGHT_COLUMNS: tuple[str, ...] = ("t",) + tuple(c for f in fields(CycleRecord) for c in f.metadata["columns"])
