"""The offboard runner: the paper's outer loop flying a PX4 or ArduPilot vehicle over MAVLink.

A flight, each step confirmed from the vehicle's own reports, one module per phase:

 1. setup     wait for the autopilot's HEARTBEAT and identify it; request the telemetry at the
              control rate, EXTENDED_SYS_STATE, HOME_POSITION and 10 Hz heartbeats; read the hover
              thrust and the autopilot's offboard parameters; wait for a valid local position
 2. plan      (pure) anchor the scenario at the take-off point or the vehicle, the take-off /
              transfer and its bounds, the engage steps
 3. pacing    real time at the rate, or lockstep with a simulated vehicle; stream setpoints
    stream    (current attitude, safe thrust) for >= runner.prestream_s, then
 4. engage    arm / switch mode in the autopilot's order (PX4: arm, OFFBOARD; ArduPilot:
              GUIDED_NOGPS, arm); the setpoint sent with the last engage command is already the
              controller's: the flight clock starts there. The position baseline on ArduPilot
              from the ground ends with NAV_TAKEOFF: then nothing is sent (takeoff: a position
              target would keep it on the ground) until its own take-off is complete, and the
              flight clock starts there
 5. flight    take-off / transfer, settle, scenario: reference, outer law, setpoint, the cycle's
              record (cycle.CycleRecord, the flight.csv columns); with --baseline position the
              setpoint producer is baseline.PositionBaseline (the reference as the autopilot's own
              position target, SET_POSITION_TARGET_LOCAL_NED) instead of our outer law
 6. handover  stop streaming, hold or land (runner.end_action), confirmed; landed and disarmed;
              parameters restored (params)

`monitor` checks every cycle once setpoints stream; a fault's action is taken in the cycle that
detects it (handover.Handover.act_on_fault):

    fault                                   action
    stale telemetry (> telemetry_max_age_s) stop streaming + runner.failsafe_action
    lost heartbeat / link closed            stop streaming (the autopilot's own offboard-loss
                                            failsafe acts) + the failsafe action, best effort
    vehicle left OFFBOARD / disarmed        stop streaming (someone else has the vehicle)
    the autopilot's take-off not up in time the failsafe action (on the ground: disarm)
    state outside the bounds' domain        stop streaming + failsafe action
    non-finite command / invalid setpoint   never sent; stop streaming + failsafe action
    Ctrl-C / SIGTERM                        stop streaming + failsafe action, exit 130 / 143
    an exception in our own loop            stop streaming + failsafe action, exit 6 (internal_error)

The records go out as they are made (recording.Recording): a crash loses at most the last second,
and a failed write (a full disk) stops that log, not the flight.

`runner.Runner` runs the phases in that order and is the one place the phase changes.
"""

from offboard.runner.cycle import FLIGHT_COLUMNS, CycleRecord
from offboard.runner.engage import Answer, Engage
from offboard.runner.monitor import FaultFound, Monitor, Tick
from offboard.runner.outcome import EXIT_CODES, Event, Fault, FaultReport, FlightResult, Outcome
from offboard.runner.phases import Phase
from offboard.runner.plan import EngageStep, FlightPlan, VehicleAtStart, make_plan
from offboard.runner.runner import Runner
from offboard.runner.settings import Baseline, Law, Pacing, RunnerSettings
from offboard.runner.stream import Timing

__all__ = [
    "EXIT_CODES",
    "FLIGHT_COLUMNS",
    "Answer",
    "Baseline",
    "CycleRecord",
    "Engage",
    "EngageStep",
    "Event",
    "Fault",
    "FaultFound",
    "FaultReport",
    "FlightPlan",
    "FlightResult",
    "Law",
    "Monitor",
    "Outcome",
    "Pacing",
    "Phase",
    "Runner",
    "RunnerSettings",
    "Tick",
    "Timing",
    "VehicleAtStart",
    "make_plan",
]
