"""A fleet started on the ground: where each vehicle is taken to stand, and the check, before
anything is armed, that the vehicles stand where the formation says.

The rule (the airborne case's, on the ground). A vehicle that starts landed is taken to stand at
its formation place: its take-off point is the fleet frame's (offsets_m[i] x, offsets_m[i] y) at
ground level (RunnerSettings.takeoff_place_enu_m; offboard.runner.plan.landed_origin), its
scenario origin that point minus the place plus runner.origin_altitude_m up. An offset's z is
flown above the ground (the vehicles' ground levels are taken to be the same).

The check. The vehicles' local frames are their own, so only their global positions can tell
where they stand relative to each other: each landed vehicle's take-off point in lat / lon (its
estimate now carried through HOME_POSITION's global / local pair), and for every pair of landed
vehicles the measured horizontal offset (east, north) is compared with the formation's. Refused:
 - two formation places (or two measured take-off points) within fleet.min_separation_m +
   margin_m of each other (the rule fleet_configs applies to the initial positions);
 - a measured offset more than PLACE_TOLERANCE_FRACTION x fleet.min_separation_m from the
   formation's. The separation barrier keeps the vehicles' fleet-frame positions min_separation_m
   apart; a pair whose frames disagree by e metres can truly come min_separation_m - e close.
   Half of min_separation_m keeps at least half of it whatever the error's direction, and is far
   above what the measurement adds on the ground (centimetres between simulated or RTK fixes).
   Two plain GNSS receivers differ by a metre or more: such a fleet needs RTK, or a larger
   min_separation_m, to pass, which is the honest answer.
Heights are not compared (GNSS altitude is metres off between receivers; the ground is taken to
be level). A vehicle without HOME_POSITION (no global position: indoors) cannot be checked: a note
says so and it flies on the rule alone. Airborne vehicles are not checked (their homes are where
they took off, not where they are).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.linalg import Vec3
from offboard.control.separation import SeparationParams
from offboard.conversions import frames
from offboard.link.truth import HomePair

PLACE_TOLERANCE_FRACTION = 0.5  # of fleet.min_separation_m: how far the measured offsets may be off

Geodetic = tuple[float, float, float]  # lat deg, lon deg, alt m AMSL


@dataclass(frozen=True)
class GroundPlace:
    """A landed vehicle: where the formation puts it (fleet frame x east, y north, m) and where it
    stands (its take-off point, lat deg, lon deg, alt m AMSL; None without HOME_POSITION)."""

    place_enu_m: tuple[float, float]
    geodetic: Geodetic | None


def takeoff_geodetic(pos_enu_m: Vec3, home: HomePair | None) -> Geodetic | None:
    """The take-off point (local ENU m, the estimate) in lat / lon / alt through HOME_POSITION's
    global / local pair (None without one)."""
    if home is None:
        return None
    lat, lon, alt, x, y, z = home
    return frames.geodetic_from_local_ned(frames.ned_from_enu(pos_enu_m), (lat, lon, alt), (x, y, z))


def measured_offset_enu_m(a: Geodetic, b: Geodetic) -> tuple[float, float]:
    """Where b stands from a, horizontal (east, north) m, on the tangent plane at a."""
    north, east, _down = frames.ned_from_geodetic(b[0], b[1], b[2], a[0], a[1], a[2])
    return east, north


def place_tolerance_m(sep: SeparationParams) -> float:
    return PLACE_TOLERANCE_FRACTION * sep.min_separation_m


def _pair(i: int, j: int, a: GroundPlace, b: GroundPlace, sep: SeparationParams) -> tuple[str | None, str | None]:
    """(the refusal, the measurement's note) for the landed vehicles i < j."""
    allowed = sep.min_separation_m + sep.margin_m
    inside = f"inside fleet.min_separation_m {sep.min_separation_m:g} m + margin_m {sep.margin_m:g} m"
    ex, ey = b.place_enu_m[0] - a.place_enu_m[0], b.place_enu_m[1] - a.place_enu_m[1]
    if math.hypot(ex, ey) <= allowed:
        why = (
            f"vehicles {i} and {j} start on the ground and their formation places (fleet.offsets_m x, y) are "
            f"{math.hypot(ex, ey):.2f} m apart, {inside}: landed vehicles take off at their places"
        )
        return why, None
    if a.geodetic is None or b.geodetic is None:
        return None, None
    mx, my = measured_offset_enu_m(a.geodetic, b.geodetic)
    off, tol = math.hypot(mx - ex, my - ey), place_tolerance_m(sep)
    note = f"vehicles {i} -> {j}: measured (east, north) ({mx:+.2f}, {my:+.2f}) m, formation ({ex:+.2f}, {ey:+.2f}) m"
    if off > tol:
        why = (
            f"vehicles {i} and {j} do not stand where the formation says: vehicle {j} is ({mx:+.2f}, {my:+.2f}) m "
            f"(east, north) from vehicle {i} by their HOME_POSITIONs, the formation's offsets say "
            f"({ex:+.2f}, {ey:+.2f}) m: {off:.2f} m off, more than {tol:.2f} m (half fleet.min_separation_m); "
            "place them at their formation places or set fleet.offsets_m to where they stand"
        )
        return why, note
    if math.hypot(mx, my) <= allowed:
        why = f"vehicles {i} and {j} stand {math.hypot(mx, my):.2f} m apart on the ground, {inside}"
        return why, note
    return None, note


def check_ground_places(places: dict[int, GroundPlace], sep: SeparationParams) -> tuple[str | None, list[str]]:
    """Every pair of landed vehicles (module docstring): (the first refusal or None, the notes:
    each measured pair, each vehicle that could not be checked)."""
    notes = [
        f"vehicle {i}: no HOME_POSITION: its place on the ground is not checked"
        for i, p in sorted(places.items())
        if p.geodetic is None
    ]
    refusal = None
    keys = sorted(places)
    for n, i in enumerate(keys):
        for j in keys[n + 1 :]:
            why, note = _pair(i, j, places[i], places[j], sep)
            if note is not None:
                notes.append(note)
            refusal = refusal or why
    return refusal, notes
