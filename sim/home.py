"""Home: where the vehicle took off (or will), geodetic and in the local NED frame."""

from __future__ import annotations

from dataclasses import dataclass

from offboard.conversions.frames import geodetic_from_ned


@dataclass(frozen=True, slots=True)
class Home:
    """Home: geodetic (deg, deg, m AMSL) and its place in LOCAL_NED (m). The local NED origin is at
    geodetic (lat_deg, lon_deg) and altitude origin_alt_m."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    pos_ned_m: tuple[float, float, float]

    @property
    def origin_alt_m(self) -> float:
        return self.alt_m + self.pos_ned_m[2]  # home is pos_ned_m[2] below the origin (down +)

    def geodetic_of(self, pos_ned_m) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt m AMSL) of a local NED position (tangent plane at the origin)."""
        return geodetic_from_ned(pos_ned_m, self.lat_deg, self.lon_deg, self.origin_alt_m)
