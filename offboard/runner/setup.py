"""Set-up, before anything is streamed (blocking): connect, wait for the autopilot's HEARTBEAT and
identify it, request the telemetry at the control rate (ODOMETRY, or LOCAL_POSITION_NED +
ATTITUDE_QUATERNION), 10 Hz heartbeats, EXTENDED_SYS_STATE and HOME_POSITION, read the hover
thrust (MPC_THR_HOVER / MOT_THST_HOVER) and the autopilot's offboard parameters (ArduPilot:
GUID_OPTIONS bit 3, thrust is thrust, checked by its echo), judge the autopilot's own offboard-loss
failsafe (offboard.runner.loss_failsafe: refused when a dead runner's last setpoint would fly on),
and wait for a valid local position."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mav

from offboard.config.types import Config
from offboard.conversions.thrust_model import ThrustModel
from offboard.link.autopilot import GUID_OPTIONS_THRUST_AS_THRUST, Autopilot, AutopilotKind, IdentifyError, identify
from offboard.link.commands import Command
from offboard.link.connection import LinkError
from offboard.link.link import Link
from offboard.link.params import ParamResult
from offboard.link.setpoint import ThrustRange, thrust_range
from offboard.link.telemetry import Source
from offboard.runner.journal import Journal
from offboard.runner.loss_failsafe import LossFailsafe, judge_ardupilot, judge_px4
from offboard.runner.outcome import Abort, Outcome
from offboard.runner.params import ChangedParams
from offboard.runner.plan import VehicleAtStart
from offboard.runner.settings import HoverThrustSource, RunnerSettings

HEARTBEAT_RATE_HZ = 10.0
FAST_HEARTBEAT_TIMEOUT_S = 0.5  # the heartbeat timeout when the vehicle sends HEARTBEAT_RATE_HZ
STATUS_RATE_HZ = 5.0  # EXTENDED_SYS_STATE, GLOBAL_POSITION_INT
STREAM_ANSWER_TIMEOUT_S = 4.0
PARAM_TIMEOUT_S = 3.0
POSITION_POLL_S = 0.5
POSITION_NOTE_EVERY_S = 5.0
POSITION_HEARTBEAT_TIMEOUT_S = 3.0  # at least this long without a heartbeat while waiting for a position
FALLBACK_MESSAGES = (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mav.MAVLINK_MSG_ID_ATTITUDE_QUATERNION)


@dataclass(frozen=True)
class VehicleSetup:
    autopilot: Autopilot
    thrust_model: ThrustModel
    thrust_range: ThrustRange
    heartbeat_timeout_s: float  # shortened when the vehicle agreed to fast heartbeats
    at_start: VehicleAtStart


class Setup:
    def __init__(
        self,
        cfg: Config,
        settings: RunnerSettings,
        link: Link,
        journal: Journal,
        changed_params: ChangedParams,
        signal_name: Callable[[], str | None],
    ):
        self.cfg = cfg
        self.changed_params = changed_params
        self.s = settings
        self.link = link
        self.journal = journal
        self.signal_name = signal_name

    def run(self) -> VehicleSetup:
        """Raises Abort (no connection, refused, interrupted)."""
        ap = self._connect()
        heartbeat_timeout_s = self._request_streams(ap)
        self._request_truth(ap)
        model = self._hover_thrust(ap)
        lim = self.cfg.limits
        if ap.kind is AutopilotKind.PX4:
            self._px4_params()
        else:
            self._ardupilot_params()
        return VehicleSetup(
            ap,
            model,
            thrust_range(model, lim.thrust_min_n, lim.thrust_max_n),
            heartbeat_timeout_s,
            self._wait_position(ap),
        )

    def _wait(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        def pred() -> bool:
            name = self.signal_name()
            if name is not None:
                raise Abort(Outcome.INTERRUPTED, f"{name} received before take-off")
            return predicate()

        return self.link.wait_for(pred, timeout_s)

    def _connect(self) -> Autopilot:
        s, link, log = self.s, self.link, self.journal.log
        ep = link.connection.endpoint
        log("link", f"connecting to {ep.text or ep} (up to {s.connect_timeout_s:g} s)")
        try:
            link.open(s.connect_timeout_s)
            log("link", f"opened {ep.text or ep}")
            self._wait(lambda: link.connection.vehicle is not None, s.connect_timeout_s)
        except LinkError as exc:
            raise Abort(Outcome.NO_CONNECTION, str(exc)) from None
        hb = link.connection.vehicle
        if hb is None:
            raise Abort(Outcome.NO_CONNECTION, self._no_heartbeat_reason())
        try:
            ap = identify(hb, s.autopilot)
        except IdentifyError as exc:
            raise Abort(Outcome.REFUSED, str(exc)) from None
        link.autopilot = ap
        self.journal.info["autopilot"] = ap.name
        log(
            "link",
            f"heartbeat: {ap.name} sysid {hb.sysid} compid {hb.compid}, mode "
            f"{ap.mode_name(hb.custom_mode)}, {'armed' if hb.armed else 'disarmed'}",
        )
        return ap

    def _no_heartbeat_reason(self) -> str:
        link, ep = self.link, self.link.connection.endpoint
        text = f"no heartbeat from {ep.text or ep} within {self.s.connect_timeout_s:g} s"
        c = link.connection.counters
        if c.unsigned_rejected:
            text += f" ({c.unsigned_rejected} unsigned messages refused: the vehicle does not sign; drop --signing-key)"
        elif c.bad_data:
            text += f" ({c.bad_data} undecodable packets: wrong --signing-key, or not MAVLink)"
        elif c.received:
            text += f" ({c.received} messages, none a flight controller's heartbeat)"
        elif ep.transport.value == "tcp" and ep.port == 5760:
            text += " (ArduPilot SITL serves one client on 5760: is MAVProxy connected? try 5762)"
        return text

    def _request_streams(self, ap: Autopilot) -> float:
        """Telemetry at the control rate, heartbeats and status; returns the heartbeat timeout to use."""
        link, rate, log = self.link, self.s.rate_hz, self.journal.log
        link.telemetry.set_source(ap.telemetry_source)
        cmds = [link.commands.set_message_interval(m, rate) for m in ap.telemetry_messages()]
        # heartbeats faster than 1 Hz (where the autopilot allows it) so that a mode change by
        # someone else is seen within HEARTBEAT_RATE_HZ's period, not a second
        hb_cmd = link.commands.set_message_interval(mav.MAVLINK_MSG_ID_HEARTBEAT, HEARTBEAT_RATE_HZ)
        extra = [hb_cmd, link.commands.set_message_interval(mav.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, STATUS_RATE_HZ)]
        if ap.kind is AutopilotKind.ARDUPILOT:
            extra.append(link.commands.set_message_interval(mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, STATUS_RATE_HZ))
        extra.append(link.commands.request_message(mav.MAVLINK_MSG_ID_HOME_POSITION))
        self._wait(lambda: all(c.done for c in cmds + extra), STREAM_ANSWER_TIMEOUT_S)
        refused = _refused(cmds)
        if refused and ap.telemetry_source == Source.ODOMETRY:
            log("link", f"{refused[0].describe()}: falling back to LOCAL_POSITION_NED + ATTITUDE_QUATERNION")
            link.telemetry.set_source(Source.POSITION_AND_ATTITUDE)
            cmds = [link.commands.set_message_interval(m, rate) for m in FALLBACK_MESSAGES]
            self._wait(lambda: all(c.done for c in cmds), STREAM_ANSWER_TIMEOUT_S)
            refused = _refused(cmds)
        if refused:
            raise Abort(Outcome.REFUSED, f"vehicle refused the telemetry rate: {refused[0].describe()}")
        for c in cmds:
            if c.timed_out or not c.done:
                log("link", f"{c.describe()} (continuing; the stream may already run){link.connection.signing_hint()}")
        info = self.journal.info
        info["telemetry_source"] = link.telemetry.source
        info["heartbeat_hz"] = HEARTBEAT_RATE_HZ if hb_cmd.accepted else 1.0
        timeout_s = self.s.heartbeat_timeout_s
        if hb_cmd.accepted:
            timeout_s = min(timeout_s, FAST_HEARTBEAT_TIMEOUT_S)
        else:
            log("link", f"{hb_cmd.describe()}: heartbeats stay at 1 Hz, a mode change is seen within 1 s")
        info["heartbeat_timeout_s"] = timeout_s
        log("link", f"requested {link.telemetry.source} at {rate:g} Hz")
        return timeout_s

    def _request_truth(self, ap: Autopilot) -> None:
        """Ask for the simulator's ground truth at the control rate, without waiting: a real vehicle
        refuses or ignores it (one attempt, so it holds the command queue for one retry period at
        most), and the flight records whatever truth arrives (`Telemetry.truth`)."""
        name = mav.mavlink_map[ap.truth_message_id].msgname
        self.link.commands.send(
            mav.MAV_CMD_SET_MESSAGE_INTERVAL,
            (ap.truth_message_id, 1e6 / self.s.rate_hz),
            f"SET_MESSAGE_INTERVAL({name})",
            max_attempts=1,
            supersede=False,
        )
        self.journal.log("link", f"requested {name} at {self.s.rate_hz:g} Hz (ground truth: a simulator offers it)")

    def _param(self, name: str, value: float | None = None, param_type: int = mav.MAV_PARAM_TYPE_REAL32) -> ParamResult:
        """Read (value None) or set a parameter; waits for its PARAM_VALUE."""
        params = self.link.params
        req = params.read(name) if value is None else params.set(name, value, param_type)
        self._wait(lambda: req.done, PARAM_TIMEOUT_S)
        return params.settle(req)

    def _hover_thrust(self, ap: Autopilot) -> ThrustModel:
        s, log = self.s, self.journal.log
        hover, source = s.hover_thrust_norm, "config"
        if s.hover_thrust_source is HoverThrustSource.VEHICLE:
            req = self._param(ap.hover_thrust_param)
            if req.ok and req.value is not None and ap.valid_hover_thrust(req.value):
                hover, source = float(req.value), ap.hover_thrust_param
            elif req.ok:
                log("param", f"{ap.hover_thrust_param} = {req.value} is implausible; using the config's {hover}")
            else:
                log("param", f"{ap.hover_thrust_param} not reported; using the config's hover thrust {hover}")
        model = ThrustModel(self.cfg.model.mass_kg, self.cfg.model.gravity_m_s2, hover)
        self.journal.info["hover_thrust_norm"] = hover
        self.journal.info["hover_thrust_source"] = source
        log(
            "param",
            f"hover thrust {hover:.3f} ({source}): {model.newtons_per_unit:.2f} N per "
            f"unit thrust for the nominal {self.cfg.model.mass_kg:g} kg",
        )
        return model

    def _read(self, name: str) -> float | None:
        """A parameter's value as the vehicle reports it (None: not reported)."""
        req = self._param(name)
        return req.value if req.ok else None

    def _loss_failsafe(self, judged: LossFailsafe) -> None:
        """Record and print what the autopilot does once we are gone; refuse what would leave
        the vehicle flying our last setpoint (offboard.runner.loss_failsafe)."""
        self.journal.info["offboard_loss_failsafe"] = judged.summary()
        self.journal.log("param", judged.line)
        if judged.refusal is not None:
            raise Abort(Outcome.REFUSED, judged.refusal)

    def _px4_params(self) -> None:
        fwd = self._param("MAV_FWDEXTSP")
        if fwd.ok and fwd.value is not None and int(fwd.value) == 0:
            raise Abort(Outcome.REFUSED, "MAV_FWDEXTSP = 0: PX4 ignores external setpoints (set it to 1)")
        loss_t = self._read("COM_OF_LOSS_T")
        self.journal.info["COM_OF_LOSS_T"] = loss_t
        self._loss_failsafe(judge_px4(loss_t, self._read("COM_OBL_RC_ACT"), self._read("COM_RCL_EXCEPT")))

    def _ardupilot_params(self) -> None:
        """The offboard-loss failsafe judged (before anything is changed), then GUID_OPTIONS bit 3
        set (confirmed by its echo; the old value restored after the flight)."""
        log = self.journal.log
        timeout = self._read("GUID_TIMEOUT")
        self.journal.info["GUID_TIMEOUT"] = timeout
        fs_gcs = self._read("FS_GCS_ENABLE")
        gcs_timeout = gcs_sysid = None
        if fs_gcs is not None and int(fs_gcs) != 0:  # whose heartbeats it watches, and how long
            gcs_timeout, gcs_sysid = self._read("FS_GCS_TIMEOUT"), self._read("MAV_GCS_SYSID")
            if gcs_sysid is None:  # its older name
                gcs_sysid = self._read("SYSID_MYGCS")
        our_sysid = self.link.connection.source_system
        self._loss_failsafe(judge_ardupilot(timeout, fs_gcs, gcs_timeout, gcs_sysid, our_sysid))
        req = self._param("GUID_OPTIONS")
        if not req.ok or req.value is None:
            raise Abort(Outcome.REFUSED, "ArduPilot did not report GUID_OPTIONS; cannot make thrust mean thrust")
        current = int(req.value)
        self.journal.info["GUID_OPTIONS_before"] = current
        if not current & GUID_OPTIONS_THRUST_AS_THRUST:
            want = current | GUID_OPTIONS_THRUST_AS_THRUST
            set_req = self._param("GUID_OPTIONS", want, req.param_type or mav.MAV_PARAM_TYPE_INT32)
            if not set_req.ok:
                got = "no echo" if set_req.value is None else f"echo {set_req.value:g}"
                raise Abort(Outcome.REFUSED, f"ArduPilot did not confirm GUID_OPTIONS = {want} ({got})")
            self.changed_params.remember("GUID_OPTIONS", float(current))
            log("param", f"GUID_OPTIONS {current} -> {want} (thrust is thrust), confirmed by echo")
        else:
            log("param", f"GUID_OPTIONS = {current}: thrust is already thrust")

    def _wait_position(self, ap: Autopilot) -> VehicleAtStart:
        link, s, clock = self.link, self.s, self.journal.clock
        telemetry = link.telemetry
        t0 = clock()
        next_note = t0 + POSITION_NOTE_EVERY_S
        while not self._wait(lambda: telemetry.snapshot() is not None, POSITION_POLL_S):
            now = clock()
            if link.connection.heartbeat_age_s(now) > max(s.heartbeat_timeout_s, POSITION_HEARTBEAT_TIMEOUT_S):
                raise Abort(Outcome.NO_CONNECTION, "vehicle heartbeat lost while waiting for its position")
            if now - t0 > s.position_timeout_s:
                hint = ""
                if telemetry.rejected:
                    hint = f" ({telemetry.rejected} invalid samples: {telemetry.rejected_reason})"
                elif ap.kind is AutopilotKind.ARDUPILOT:
                    hint = " (ArduPilot publishes LOCAL_POSITION_NED once its EKF has an origin)"
                raise Abort(Outcome.NO_CONNECTION, f"no valid local position within {s.position_timeout_s:g} s{hint}")
            if now >= next_note:
                next_note = now + POSITION_NOTE_EVERY_S
                gp = " (GLOBAL_POSITION_INT seen, EKF origin pending)" if telemetry.status.global_position_rx_s else ""
                self.journal.log("wait", f"waiting for the vehicle's local position, {now - t0:.0f} s{gp}")
        st, hb = telemetry.snapshot(), link.connection.vehicle
        assert st is not None and hb is not None
        self.journal.log(
            "link",
            "position valid: ENU ({:.2f}, {:.2f}, {:.2f}) m, yaw {:.1f} deg".format(
                *st.pos_enu_m, math.degrees(st.yaw_enu_rad)
            ),
        )
        status = telemetry.status
        return VehicleAtStart(
            st.pos_enu_m, st.yaw_enu_rad, hb.armed, hb.custom_mode, status.landed_state, status.home_enu_m
        )


def _refused(cmds: list[Command]) -> list[Command]:
    """The commands the vehicle answered with a refusal (an unanswered one is not refused)."""
    return [c for c in cmds if c.refused]
