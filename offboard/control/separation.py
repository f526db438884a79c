"""Separation between vehicles by the barrier idea: a minimum distance d_min between two vehicles
as a constraint on their relative position, enforced by a barrier term added to each vehicle's
outer law (`offboard fleet`). Pure: the others' latest estimates come in as `Peer`s.

The constraint. For vehicles i and j (ENU positions p_i, p_j, velocities v_i, v_j) let

    r = p_i - p_j,   rho = ||r||,   n = r / rho   (from j to i),
    h = rho - d_min - delta                        (the gap; delta: the information margin below)

and require h > 0. h has relative degree two: with p''_i = a_i the acceleration delivered,

    h'  = n'(v_i - v_j)
    h'' = n'(a_i - a_j) + ||w_perp||^2 / rho,      w = v_i - v_j, w_perp = w - (n'w) n,

and the centripetal part is >= 0 (turning about each other only opens the gap).

The barrier. As the position bounds' transform goes to infinity at a bound, a potential that goes
to infinity at h = 0 and vanishes (with its slope) at the activation depth h_a:

    B(h) = k (ln(h_a / h) - 1 + h / h_a)     0 < h < h_a;   B = 0 for h >= h_a
    phi(h) = -B'(h) = k (1/h - 1/h_a) >= 0   (C^1 at h_a: B(h_a) = B'(h_a) = 0; B -> inf as h -> 0)

Each vehicle adds, for each peer j inside the zone, the repulsion along n plus a damping of the
approach,

    a_sep_i = sum_j [phi(h_ij) + c s(h_ij) max(0, -h'_ij)] n_ij,     s(h) = 1 - h / h_a,

and (inside the zone) limits how hard its own tracking law may pull it towards j: the tracking
part of the command, a_track = a_cmd - (g e3 - d_hat) (the command less what holding still
takes), is scaled down until its component along -n_ij is at most

    P(h) = pull_max / sqrt(1 - h / h_a)

(pull_max at contact, unbounded towards the zone's edge, so that the tracking comes back
continuously as a vehicle leaves the zone; scaled, not clipped: clipping along two normals in
turn can add up to a push away from the reference). The rule is reciprocal: j applies the mirror
term (its n_ji = -n_ij), so the pair's relative acceleration gets twice the repulsion. Nearer
than bound_priority_m to its own bounds a vehicle's pull is not limited: there the bounds win
and the peer, whose repulsion is the same, yields.

What it guarantees (a Lyapunov function for the gap of one pair). Let A0 bound what else enters
the relative radial acceleration: the part of the disturbances the held estimates do not cancel,
the attitude loop's shortfall in delivering the command (and the other pairs' terms, below).
While the pair approaches (h' < 0),

    h'' >= 2 phi(h) - 2 P(h) - A0

(the damping and the centripetal part only add). Take

    W(h, h') = h'^2 / 2 + 2 B(h) - integral_h^h_a (A0 + 2 P(s)) ds.

Then, for h' < 0, dW/dt = h' h'' + 2 B'(h) h' + (A0 + 2 P(h)) h'
                        <= h' (2 phi - 2 P - A0) - 2 phi h' + (A0 + 2 P) h' = 0:
W does not increase while the vehicles close in. The integral is at most A0 h_a + 4 h_a pull_max,
so an encounter that enters the zone (h = h_a, where B = 0) closing at speed v reaches at its
closest

    2 B(h_min) <= v^2 / 2 + (A0 + 4 pull_max) h_a,

and since B -> inf as h -> 0, h_min > 0: the distance stays above d_min + delta
(`guaranteed_min_gap_m` solves it for h_min). After the closest point the gap opens (h' > 0);
a later approach that starts inside the zone at (h_s, h'_s) has the same bound with
h'_s^2 / 2 + 2 B(h_s) added on the right (W at its start). The bound needs the
command delivered: phi(h_min) + P(h_min) must fit inside the tilt and thrust limits
(`required_accel_m_s2`; with the defaults, v = 0.9 m/s and A0 = 1 m/s^2: h_min = 0.18 m and
9.0 m/s^2, inside the 9.8 m/s^2 a 45 degree tilt gives); a vehicle saturated there gets less than
the law asks and the argument no longer holds, and neither does it for a vehicle within
bound_priority_m of its bounds (its pull is then not bounded by P). With three or more vehicles
each pair's argument counts the other pairs' terms in A0: the guarantee is the pair's, and it
holds for the fleet when no vehicle is squeezed between two others at once (the closed-loop test
flies three through one common crossing).

The sampled loop: at 100 Hz the barrier's stiffness near h = 0, k / h^2, must stay well below
(2 / T)^2 (as for the bounds' barrier, `barrier_margin`); a much larger gain k rings instead of
repelling (measured in the fleet study: k = 4 with h_a = 0.5 m lost the separation where k = 2
kept it).

The others' positions at the telemetry rate. A peer's estimate is known only as its last sample,
tau old (telemetry period plus latency). It is extrapolated with its own velocity,
p_j(t) ~ p_j(t - tau) + v_j tau, which leaves an error of at most a_max tau^2 / 2 in position
(a_max: the peer's largest acceleration) and |dv| tau from an error dv in its velocity; the
barrier acts on the estimated gap, so it guarantees the true one when

    delta >= a_max tau^2 / 2 + |dv| tau          (margin_m; 100 Hz, tau = 20 ms, a_max = 10
                                                  m/s^2, |dv| = 0.1 m/s: 4 mm; the default is 5 cm)

and the closing speed used for the damping is the estimate's. A peer older than `max_age_s` is
not extrapolated further than that (its own runner's stale-telemetry failsafe fires first).

Inside the zone the tracking law is deliberately not followed: the adaptive estimates (the
disturbance estimate, the thrust scale) are held while a separation term is active and until the
vehicle is back within hold_error_m of its reference, because the tracking error then comes from
the separation, not from a disturbance, and integrating it (gamma = 200 s^-2 integrates a 1 m/s
error into 2 m/s^2 in one 10 ms step) would wind the estimates up against the other vehicle (as
they are held while a limit is active).
Outside the zone the term is exactly zero and each vehicle's law, and its Lyapunov function, are
the single vehicle's. The separation and the position bounds can conflict (a peer pushing a
vehicle into its own bound): within bound_priority_m the bounds win and the peer yields; two
vehicles cornered at once, nothing here resolves. The backstops are the runner's: a gap at or
inside d_min + delta makes `separation_term` raise (nothing is sent: the failsafe, and in a fleet
every other vehicle holds), as a state outside the bounds does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.control.barrier import PositionBounds
from offboard.control.linalg import ZERO3, Vec3, add, dot, scale, sub
from offboard.control.outer_loop import (
    Method,
    OuterDiagnostics,
    OuterParams,
    advance_adaptive,
    command_from_accel,
    position_law,
)
from offboard.control.position import PositionAdaptiveState
from offboard.control.thrust_attitude import LimitedThrust
from offboard.control.types import AttitudeThrustCommand, ReferenceSample, TranslationalState


@dataclass(frozen=True, slots=True)
class SeparationParams:
    """min_separation_m: d_min; margin_m: delta (for the others' information age, see above);
    activation_m: h_a, the zone's depth beyond d_min + delta; gain_m2_s2: k; damping_1_s: c;
    approach_accel_max_m_s2: the tracking law's largest pull towards a peer inside the zone;
    max_age_s: the longest a peer's estimate is extrapolated; hold_error_m: the adaptive estimates
    are held while the term acts and until the vehicle is back within this of its reference;
    bound_priority_m: nearer than this to its own bounds a vehicle's pull is not limited (the
    bounds win, the peer yields)."""

    min_separation_m: float = 0.5
    margin_m: float = 0.05
    activation_m: float = 0.7
    gain_m2_s2: float = 2.0
    damping_1_s: float = 4.0
    approach_accel_max_m_s2: float = 0.5
    max_age_s: float = 0.2
    hold_error_m: float = 0.1
    bound_priority_m: float = 0.4

    def __post_init__(self):
        for name in ("min_separation_m", "activation_m", "gain_m2_s2", "max_age_s", "hold_error_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"separation {name} must be > 0, got {getattr(self, name)}")
        for name in ("margin_m", "damping_1_s", "approach_accel_max_m_s2", "bound_priority_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"separation {name} must be >= 0, got {getattr(self, name)}")

    @property
    def zone_m(self) -> float:
        """The distance below which the term acts: d_min + delta + h_a."""
        return self.min_separation_m + self.margin_m + self.activation_m


@dataclass(frozen=True, slots=True)
class Peer:
    """Another vehicle's latest estimate in the common (fleet) frame, and how old it is."""

    pos_enu_m: Vec3
    vel_enu_m_s: Vec3 = ZERO3
    age_s: float = 0.0


@dataclass(frozen=True, slots=True)
class SeparationTerm:
    """The term for one cycle: the acceleration added (ENU, m/s^2), whether any peer is in the
    zone, the smallest estimated distance to a peer (inf without peers), the normals (from each
    active peer to us) along which the tracking pull is limited, and each one's limit."""

    accel_enu_m_s2: Vec3
    active: bool
    min_distance_m: float
    normals: tuple[Vec3, ...] = ()
    pull_limits_m_s2: tuple[float, ...] = ()


def barrier_potential(h_m: float, p: SeparationParams) -> float:
    """B(h): inf at h <= 0, 0 from h_a on."""
    if h_m <= 0.0:
        return math.inf
    ha = p.activation_m
    if h_m >= ha:
        return 0.0
    return p.gain_m2_s2 * (math.log(ha / h_m) - 1.0 + h_m / ha)


def repulsion(h_m: float, p: SeparationParams) -> float:
    """phi(h) = -B'(h), the repulsive acceleration per vehicle; inf at h <= 0."""
    if h_m <= 0.0:
        return math.inf
    if h_m >= p.activation_m:
        return 0.0
    return p.gain_m2_s2 * (1.0 / h_m - 1.0 / p.activation_m)


def extrapolated(peer: Peer, p: SeparationParams) -> Vec3:
    """The peer's position now: its last sample moved on by its velocity over its age (capped)."""
    tau = min(max(peer.age_s, 0.0), p.max_age_s)
    return add(peer.pos_enu_m, scale(tau, peer.vel_enu_m_s))


def separation_term(state: TranslationalState, peers: tuple[Peer, ...], p: SeparationParams) -> SeparationTerm:
    """The barrier term of vehicle `state` against its peers (all in the common frame). A peer
    at or inside d_min + delta gives an infinite term: raises ValueError (never sent)."""
    acc = ZERO3
    normals: list[Vec3] = []
    limits: list[float] = []
    closest = math.inf
    for peer in peers:
        r = sub(state.pos_enu_m, extrapolated(peer, p))
        rho = math.sqrt(dot(r, r))
        closest = min(closest, rho)
        h = rho - p.min_separation_m - p.margin_m
        if h >= p.activation_m:
            continue
        if h <= 0.0:
            raise ValueError(f"separation lost: {rho:.3f} m from a peer (minimum {p.min_separation_m:g} m)")
        n = scale(1.0 / rho, r)
        closing = -dot(n, sub(state.vel_enu_m_s, peer.vel_enu_m_s))
        magnitude = repulsion(h, p) + p.damping_1_s * (1.0 - h / p.activation_m) * max(0.0, closing)
        acc = add(acc, scale(magnitude, n))
        normals.append(n)
        limits.append(pull_limit(h, p))
    return SeparationTerm(acc, bool(normals), closest, tuple(normals), tuple(limits))


def pull_limit(h_m: float, p: SeparationParams) -> float:
    """P(h) = pull_max / sqrt(1 - h/h_a): the most the tracking law may pull towards a peer at gap
    h; pull_max at contact, growing without bound towards the zone's edge, so that a vehicle
    leaving the zone gets its tracking back continuously (its integral over the zone is
    2 h_a pull_max, which is what enters the guarantee)."""
    if h_m >= p.activation_m:
        return math.inf
    return p.approach_accel_max_m_s2 / math.sqrt(1.0 - max(h_m, 0.0) / p.activation_m)


def limit_pull(track_enu_m_s2: Vec3, normals: tuple[Vec3, ...], limits_m_s2: tuple[float, ...]) -> Vec3:
    """The tracking acceleration scaled down (never turned) until its component towards each
    active peer (along -n) is at most that peer's limit. Scaling, not clipping peer by peer:
    clipping along two normals in turn can add up to a push away from the reference."""
    k = 1.0
    for n, lim in zip(normals, limits_m_s2):
        along = dot(track_enu_m_s2, n)
        if along < -lim:
            k = min(k, lim / -along)
    return scale(k, track_enu_m_s2)


def separated_accel(
    accel_cmd_enu_m_s2: Vec3, gravity_m_s2: float, disturbance_hat_m_s2: Vec3, term: SeparationTerm, limit: bool = True
) -> Vec3:
    """The law's thrust acceleration (gravity included) with the pull limited and the term added.
    What is limited is the tracking part: the command less what holding still takes, g e3 less
    the disturbance estimate (the 2 kg model flying a 1.6 kg vehicle needs 2.4 m/s^2 less than
    g, and that must not be scaled away)."""
    if not term.active:
        return accel_cmd_enu_m_s2
    d = disturbance_hat_m_s2
    hold = (-d[0], -d[1], gravity_m_s2 - d[2])
    track = sub(accel_cmd_enu_m_s2, hold)
    if limit:
        track = limit_pull(track, term.normals, term.pull_limits_m_s2)
    return add(add(track, hold), term.accel_enu_m_s2)


def separated_outer_step(
    state: TranslationalState,
    ref: ReferenceSample,
    params: OuterParams,
    adaptive: PositionAdaptiveState,
    dt_s: float,
    peers: tuple[Peer, ...],
    sep: SeparationParams,
) -> tuple[AttitudeThrustCommand, PositionAdaptiveState, OuterDiagnostics, SeparationTerm]:
    """`outer_step` with the separation term: the law, the pull limited and the barrier added,
    then the limits; the adaptive estimates are held while the term is active."""
    out = position_law(state, ref, params, adaptive)
    term = separation_term(state, peers, sep)
    limit = room_m(state.pos_enu_m, params.bounds) >= sep.bound_priority_m
    a = separated_accel(out.accel_cmd_enu_m_s2, params.model.gravity_m_s2, adaptive.disturbance_hat_m_s2, term, limit)
    scale_hat = adaptive.thrust_scale_hat if params.method is Method.ADAPTIVE else 1.0
    cmd, limited = command_from_accel(a, ref, params, scale_hat)
    pushed = term.active or math.dist(state.pos_enu_m, ref.pos_enu_m) > sep.hold_error_m
    if pushed:  # the tracking error is the separation's, not a disturbance's: hold the estimates
        held = LimitedThrust(limited.thrust_enu_n, True, limited.thrust_limited)
        adaptive = advance_adaptive(adaptive, out, params, held, dt_s)
    else:
        adaptive = advance_adaptive(adaptive, out, params, limited, dt_s)
    diag = OuterDiagnostics(a, limited.thrust_enu_n, limited.tilt_limited, limited.thrust_limited, out.eps1, out.eps2)
    return cmd, adaptive, diag, term


def room_m(pos_enu_m: Vec3, bounds: PositionBounds) -> float:
    """The distance from pos to the nearest face of its bounds (negative outside)."""
    lo, hi = bounds.lower_m, bounds.upper_m
    return min(min(pos_enu_m[i] - lo[i], hi[i] - pos_enu_m[i]) for i in range(3))


def guaranteed_min_gap_m(closing_speed_m_s: float, push_m_s2: float, p: SeparationParams) -> float:
    """The smallest gap h (beyond d_min + delta) an encounter entering the zone at closing speed
    v can reach when, besides the limited pulls, everything else pushes the pair together with at
    most A0 = push: the h with 2 B(h) = v^2/2 + (A0 + 4 pull_max) h_a (see the module's
    docstring), by bisection."""
    budget = 0.5 * closing_speed_m_s**2 + (push_m_s2 + 4.0 * p.approach_accel_max_m_s2) * p.activation_m
    if budget <= 0.0:
        return p.activation_m
    lo, hi = 0.0, p.activation_m  # 2B(lo) = inf > budget >= 2B(hi) = 0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if 2.0 * barrier_potential(mid, p) > budget:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12:
            break
    return hi


def required_accel_m_s2(closing_speed_m_s: float, push_m_s2: float, p: SeparationParams) -> float:
    """The acceleration a vehicle must be able to deliver for that guarantee: the repulsion at the
    guaranteed closest gap plus the pull allowed there (the damping's part aside)."""
    h = guaranteed_min_gap_m(closing_speed_m_s, push_m_s2, p)
    return repulsion(h, p) + pull_limit(h, p)
