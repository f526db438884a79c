"""The simulator's ground truth, when the autopilot offers it, in the estimate's local frame.

PX4 SITL sends HIL_STATE_QUATERNION (lat / lon in 1e-7 deg, alt in mm AMSL; its time_usec is 0 in
SIH), ArduPilot SITL sends SIM_STATE (lat_int / lon_int in 1e-7 deg, alt in m AMSL). Neither has a
usable timestamp, so a sample is kept with its receive time. The truth is put into the local NED
frame of the estimate through HOME_POSITION's pair of global and local coordinates (home's
geodetic position and its local x, y, z), the method `offboard analyze` uses on recorded files. A
real vehicle sends neither message: then there is no truth and nothing here is used.
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.control.linalg import Vec3, is_finite
from offboard.conversions import frames

TRUTH_TYPES = ("HIL_STATE_QUATERNION", "SIM_STATE")
DEG_E7 = 1e-7  # lat / lon integers: 1e-7 deg
MM = 1e-3  # HOME_POSITION.altitude, HIL_STATE_QUATERNION.alt: mm

HomePair = tuple[float, float, float, float, float, float]  # lat deg, lon deg, alt m AMSL, x, y, z m NED


def truth_geodetic(msg) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m AMSL) of a HIL_STATE_QUATERNION or SIM_STATE."""
    if msg.get_type() == "HIL_STATE_QUATERNION":
        return msg.lat * DEG_E7, msg.lon * DEG_E7, msg.alt * MM
    return msg.lat_int * DEG_E7, msg.lon_int * DEG_E7, float(msg.alt)  # SIM_STATE: alt in m


def home_pair(msg) -> HomePair:
    """HOME_POSITION's global position and its place in the local NED frame."""
    return (msg.latitude * DEG_E7, msg.longitude * DEG_E7, msg.altitude * MM, msg.x, msg.y, msg.z)


def local_ned_of(geodetic: tuple[float, float, float], home: HomePair) -> Vec3:
    """A geodetic position in the local NED frame through home's global / local pair."""
    lat0, lon0, alt0, x0, y0, z0 = home
    n, e, d = frames.ned_from_geodetic(*geodetic, lat0, lon0, alt0)
    return (x0 + n, y0 + e, z0 + d)


@dataclass(frozen=True, slots=True)
class TruthSample:
    rx_s: float  # monotonic receive time
    pos_enu_m: Vec3  # local ENU, the estimate's frame


class GroundTruth:
    """Feeds on HOME_POSITION and the truth messages; keeps the two newest truth samples."""

    def __init__(self) -> None:
        self.home: HomePair | None = None
        self.kind: str | None = None  # the truth message seen first
        self.samples = 0
        self._last: TruthSample | None = None
        self._newest: TruthSample | None = None

    def handle(self, kind: str, msg, rx_s: float) -> None:
        if kind == "HOME_POSITION":
            pair = home_pair(msg)
            if is_finite(pair):
                self.home = pair
        elif kind in TRUTH_TYPES and self.home is not None and self.kind in (None, kind):
            pos_ned = local_ned_of(truth_geodetic(msg), self.home)
            if is_finite(pos_ned):
                self.kind = kind
                self.samples += 1
                self._last, self._newest = self._newest, TruthSample(rx_s, frames.enu_from_ned(pos_ned))

    def enu_at(self, rx_s: float, max_gap_s: float = 0.1) -> Vec3 | None:
        """The truth (local ENU m) at a receive time: interpolated between the two newest samples,
        the newest one beyond them (never extrapolated); None without a sample within max_gap_s."""
        new, old = self._newest, self._last
        if new is None:
            return None
        if rx_s >= new.rx_s:
            return new.pos_enu_m if rx_s - new.rx_s <= max_gap_s else None
        if old is None or rx_s <= old.rx_s:
            return (old or new).pos_enu_m
        w = (rx_s - old.rx_s) / (new.rx_s - old.rx_s)
        return (
            old.pos_enu_m[0] + w * (new.pos_enu_m[0] - old.pos_enu_m[0]),
            old.pos_enu_m[1] + w * (new.pos_enu_m[1] - old.pos_enu_m[1]),
            old.pos_enu_m[2] + w * (new.pos_enu_m[2] - old.pos_enu_m[2]),
        )
