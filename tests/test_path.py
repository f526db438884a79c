"""Issue 11, item 1: paths from files (offboard/reference/path.py, offboard/reference/path_file.py, [path]).

The least-snap spline through the waypoints (at their times, continuous to the sixth derivative,
the same as a dense solve of the continuity conditions), the time allocation that meets its
limits on the result, every named error as one line and exit 2 naming the file and the row, the
example flown in-process with the paper's disturbances tripled, and one loopback `offboard sim`.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from runner_support import PAPER, ROOT, dump_toml

import offboard_cli
from offboard.config import loading as config
from offboard.config.types import Config
from offboard.control.outer_loop import Method
from offboard.records.metrics import table2
from offboard.reference import path as P
from offboard.reference.path_file import read_waypoints
from sim.closed_loop import run

PATHS = ROOT / "configs" / "paths"
SLALOM, SQUARE, TIMED = PATHS / "slalom.csv", PATHS / "square.csv", PATHS / "slalom-timed.toml"
LIMITS = P.PathLimits(1.0, 1.0, 0.0, math.radians(45.0))


def waypoints(rows, timed=True, source="test.csv") -> P.Waypoints:
    a = np.asarray(rows, dtype=float)
    t, rest = (a[:, 0], a[:, 1:]) if timed else (None, a)
    return P.Waypoints(source, tuple(f"row {i + 2}" for i in range(len(a))), rest[:, :3], rest[:, 3], t)


def write_config(target, **sections):
    """paper.toml with the given tables updated key by key (runner_support's, whose first
    parameter is called `path`, as one of these tables is)."""
    import tomllib

    with open(PAPER, "rb") as fh:
        doc = tomllib.load(fh)
    for section, values in sections.items():
        doc.setdefault(section, {}).update(values)
    target.write_text(dump_toml(doc))
    return target


def write(tmp_path, name: str, text: str):
    p = tmp_path / name
    p.write_text(text)
    return p


def run_cli(capsys, *args) -> tuple[int, str]:
    """offboard_cli.main(args) in-process: (exit code, the one line of stderr); no traceback."""
    code = offboard_cli.main(list(args))
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    return code, lines[0]


BUILT = {
    "timed": lambda: P.build(read_waypoints(TIMED), LIMITS),
    "untimed": lambda: P.build(read_waypoints(SLALOM), LIMITS),
    "untimed, stop": lambda: P.build(read_waypoints(SQUARE), LIMITS, stop=True),
}


# ---- the interpolant ---------------------------------------------------------------------------


@pytest.mark.parametrize("case", list(BUILT))
def test_the_path_passes_through_the_waypoints_at_their_times(case):
    ref = BUILT[case]()
    w = read_waypoints({"timed": TIMED, "untimed": SLALOM, "untimed, stop": SQUARE}[case])
    yaw = P.unwrapped_yaw_rad(w.yaw_deg)
    if w.t_s is not None:
        assert ref.knots_s == pytest.approx(tuple(w.t_s), abs=0)
    for i, t in enumerate(ref.knots_s):
        for dt in (0.0, -1e-9, 1e-9):
            s = ref.sample(t + dt)
            assert s.pos_enu_m == pytest.approx(tuple(w.pos_enu_m[i]), abs=1e-8)
            assert s.yaw_enu_rad == pytest.approx(yaw[i], abs=1e-8)
    first, last = ref.sample(ref.start_s - 1.0), ref.sample(ref.end_s + 5.0)  # held, at rest
    assert first.pos_enu_m == pytest.approx(tuple(w.pos_enu_m[0])) and last.pos_enu_m == pytest.approx(
        tuple(w.pos_enu_m[-1])
    )
    assert first.vel_enu_m_s == (0.0, 0.0, 0.0) and last.acc_enu_m_s2 == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("case", list(BUILT))
def test_velocity_acceleration_and_jerk_are_continuous_at_the_knots(case):
    """Finite differences across each waypoint match the analytic derivatives (a step in any
    would show as a difference of the order of the step), and the one-sided limits agree. (At the
    ends the hold joins with C^3: the jerk's difference there is off by h |snap| / 4 < 2e-6.)"""
    ref = BUILT[case]()
    h = 1e-5
    for t in ref.knots_s:
        at, lo, hi = ref.sample(t), ref.sample(t - h), ref.sample(t + h)
        jerk = ref.jerk(t)
        for i in range(3):
            assert (hi.pos_enu_m[i] - lo.pos_enu_m[i]) / (2 * h) == pytest.approx(at.vel_enu_m_s[i], abs=1e-6)
            assert (hi.vel_enu_m_s[i] - lo.vel_enu_m_s[i]) / (2 * h) == pytest.approx(at.acc_enu_m_s2[i], abs=1e-6)
            assert (hi.acc_enu_m_s2[i] - lo.acc_enu_m_s2[i]) / (2 * h) == pytest.approx(jerk[i], abs=1e-5)
            assert ref.jerk(t - 1e-9)[i] == pytest.approx(ref.jerk(t + 1e-9)[i], abs=1e-7)
        assert (hi.yaw_enu_rad - lo.yaw_enu_rad) / (2 * h) == pytest.approx(at.yaw_rate_rad_s, abs=1e-6)
        assert (hi.yaw_rate_rad_s - lo.yaw_rate_rad_s) / (2 * h) == pytest.approx(at.yaw_acc_rad_s2, abs=1e-6)
    # and between the knots, the analytic derivatives are the derivatives
    for t in np.linspace(ref.start_s + 0.013, ref.end_s - 0.013, 17):
        at, lo, hi = ref.sample(t), ref.sample(t - h), ref.sample(t + h)
        for i in range(3):
            assert (hi.acc_enu_m_s2[i] - lo.acc_enu_m_s2[i]) / (2 * h) == pytest.approx(ref.jerk(t)[i], abs=1e-5)


def test_passing_through_the_spline_is_c6_at_the_waypoints_and_only_the_seventh_derivative_jumps():
    """The least-snap optimum's continuity (path.py's docstring): derivatives 1 to 6 agree at
    each interior waypoint (relative to their scale), the seventh does not."""
    ref = BUILT["untimed"]()
    n = len(ref.knots_s) - 1
    for order in range(1, 8):
        _, d = ref.grid(order, 8)
        d = d.reshape(n, 9, 4)
        jump = np.abs(d[:-1, -1, :] - d[1:, 0, :]).max()
        scale = np.abs(d).max()
        if order <= 6:
            assert jump <= 1e-7 * scale, order
        else:
            assert jump > 1e-3 * scale


def test_the_spline_is_the_dense_solve_of_the_continuity_conditions():
    """An independent construction: every coefficient from one dense linear system (interpolation,
    rest at both ends, continuity of derivatives 1 to 6), against the block elimination."""
    times = np.array([0.0, 2.0, 5.0, 6.0, 9.5, 12.0, 30.0])
    values = np.array([0.0, 1.5, 1.5, -1.5, -1.5, 0.3, 0.0])
    n = len(times) - 1
    a, b, r = np.zeros((8 * n, 8 * n)), np.zeros(8 * n), 0
    durations = np.diff(times)

    def row(i, s, k):
        v = np.zeros(8 * n)
        for m in range(k, 8):
            v[8 * i + m] = math.factorial(m) / math.factorial(m - k) * s ** (m - k)
        return v

    for i in range(n):
        a[r], b[r] = row(i, 0.0, 0), values[i]
        a[r + 1], b[r + 1] = row(i, durations[i], 0), values[i + 1]
        r += 2
    for k in (1, 2, 3):
        a[r], a[r + 1] = row(0, 0.0, k), row(n - 1, durations[-1], k)
        r += 2
    for i in range(n - 1):
        for k in range(1, 7):
            a[r] = row(i, durations[i], k) - row(i + 1, 0.0, k)
            r += 1
    dense = np.linalg.solve(a, b).reshape(n, 8)
    ours = P.spline(times, values[:, None])[:, :, 0]
    assert np.abs(ours - dense).max() < 1e-8 * np.abs(dense).max()


def test_the_position_extent_is_exact_between_the_samples():
    """The extent the bounds check uses (roots of the velocity) contains a 0.1 ms sample of the
    path and is reached by it within 10 um: the overshoot between waypoints is in it."""
    ref = BUILT["untimed"]()
    lo, hi = ref.position_extent(0.0, ref.end_s)
    t = np.arange(0.0, ref.end_s, 1e-4)
    p = ref.positions(t)[:, :3]
    assert (p.min(axis=0) >= np.array(lo) - 1e-12).all() and (p.max(axis=0) <= np.array(hi) + 1e-12).all()
    assert np.abs(p.min(axis=0) - lo).max() < 1e-5 and np.abs(p.max(axis=0) - hi).max() < 1e-5
    w = read_waypoints(SLALOM)
    assert hi[0] > w.pos_enu_m[:, 0].max() + 0.3  # it overshoots the outer gates by more than 30 cm


# ---- time allocation and limits ----------------------------------------------------------------


def _sampled_peaks(ref: P.PathReference, step_s: float = 5e-3) -> tuple[float, float, float, float]:
    """max |v|, |a|, |j| and |yaw rate| on a 5 ms sample through sample() and jerk() (not the grid
    the allocation used)."""
    v = a = j = y = 0.0
    for t in np.arange(0.0, ref.end_s, step_s):
        s = ref.sample(float(t))
        v, a = max(v, math.hypot(*s.vel_enu_m_s)), max(a, math.hypot(*s.acc_enu_m_s2))
        j, y = max(j, math.hypot(*ref.jerk(float(t))[:3])), max(y, abs(s.yaw_rate_rad_s))
    return v, a, j, y


@pytest.mark.parametrize(
    "limits, stop",
    [
        (P.PathLimits(1.0, 1.0, 0.0, math.radians(45.0)), False),
        (P.PathLimits(0.4, 2.0, 0.0, math.radians(90.0)), False),  # speed binds
        (P.PathLimits(2.0, 0.3, 0.0, math.radians(90.0)), False),  # acceleration binds
        (P.PathLimits(2.0, 2.0, 0.2, math.radians(90.0)), False),  # jerk binds
        (P.PathLimits(1.0, 1.0, 0.0, math.radians(10.0)), False),  # yaw rate binds
        (P.PathLimits(0.8, 0.5, 1.0, math.radians(45.0)), True),
    ],
)
def test_the_untimed_path_meets_its_limits_and_the_tightest_one_nearly(limits, stop):
    ref = P.build(read_waypoints(SQUARE if stop else SLALOM), limits, stop=stop)
    v, a, j, y = _sampled_peaks(ref)
    assert v <= limits.max_speed_m_s and a <= limits.max_acceleration_m_s2 and y <= limits.max_yaw_rate_rad_s
    if limits.max_jerk_m_s3:
        assert j <= limits.max_jerk_m_s3
    used = [v / limits.max_speed_m_s, a / limits.max_acceleration_m_s2, y / limits.max_yaw_rate_rad_s]
    if limits.max_jerk_m_s3:
        used.append(j / limits.max_jerk_m_s3)
    assert max(used) > 0.97  # not timed slower than the limits need (the margin is 1 %)


def test_the_stop_mode_flies_straight_lines_and_rests_at_every_waypoint():
    ref = BUILT["untimed, stop"]()
    w = read_waypoints(SQUARE)
    for i in range(len(ref.knots_s) - 1):
        a, b = w.pos_enu_m[i], w.pos_enu_m[i + 1]
        for u in (0.1, 0.5, 0.9):
            p = np.array(ref.sample(ref.knots_s[i] + u * (ref.knots_s[i + 1] - ref.knots_s[i])).pos_enu_m)
            off_line = np.linalg.norm(np.cross(p - a, b - a)) / np.linalg.norm(b - a)
            assert off_line < 1e-9
    for t in ref.knots_s:
        s = ref.sample(t)
        assert max(map(abs, s.vel_enu_m_s + s.acc_enu_m_s2)) < 1e-9 and max(map(abs, ref.jerk(t))) < 1e-6


def test_a_wrapping_yaw_column_is_unwrapped():
    """170 -> -170 deg is a 20 deg left turn, not 340 right; a first yaw of 350 deg is -10."""
    yaw = P.unwrapped_yaw_rad(np.array([350.0, -10.0, 100.0, -170.0, 0.0]))
    assert np.degrees(yaw) == pytest.approx([-10.0, -10.0, 100.0, 190.0, 360.0])
    ref = P.build(waypoints([[0, 0, 0, 1, 170], [4, 1, 0, 1, -170]]), LIMITS)
    rates = [ref.sample(t).yaw_rate_rad_s for t in np.linspace(0.1, 3.9, 20)]
    assert min(rates) > 0.0 and ref.sample(4.0).yaw_enu_rad == pytest.approx(math.radians(190.0))


# ---- the named errors --------------------------------------------------------------------------


def _path_config(tmp_path, path_file, **path_keys):
    return write_config(
        tmp_path / "c.toml",
        scenario={"trajectory": "path", "duration_s": 30.0},
        path={"file": str(path_file), **path_keys},
    )


HEADER = "t,x,y,z,yaw\n"
FILE_ERRORS = [
    ("times.csv", HEADER + "0,0,0,0,0\n2,1,0,0,0\n2,1,1,0,0\n", "row 4: non-increasing times: t = 2 s does not follow"),
    ("back.csv", HEADER + "0,0,0,0,0\n3,1,0,0,0\n2,1,1,0,0\n", "row 4: non-increasing times"),
    ("one.csv", HEADER + "0,0,0,0,0\n", "fewer than two waypoints: 1 waypoint"),
    ("empty.csv", "# nothing\n", "fewer than two waypoints: the file is empty"),
    ("nan.csv", HEADER + "0,0,0,0,0\n2,nan,0,0,0\n", "row 3: non-finite value: x = 'nan'"),
    ("inf.csv", HEADER + "0,0,0,0,0\n2,0,0,0,inf\n", "row 3: non-finite value: yaw = 'inf'"),
    ("word.csv", HEADER + "0,0,0,0,0\n2,0,north,0,0\n", "row 3: unreadable path file: y: expected a number"),
    ("short.csv", HEADER + "0,0,0,0,0\n2,0,0\n", "row 3: unreadable path file: 3 values for 5 columns"),
    ("cols.csv", "t,x,y,z,heading\n0,0,0,0,0\n", "row 1: unreadable path file: unknown column 'heading'"),
    ("noz.csv", "t,x,y\n0,0,0\n1,1,1\n", "row 1: unreadable path file: no column z"),
    ("path.txt", HEADER, "unreadable path file: expected a .csv or .toml file"),
    ("bad.toml", "columns = [", "unreadable path file: not valid TOML"),
    ("rows.toml", 'columns = ["x", "y", "z"]\nwaypoints = [[0, 0, 0], [1, 1]]\n', "waypoints[2]: unreadable path file"),
    ("repeat.csv", "x,y,z,yaw\n0,0,0,0\n1,0,0,0\n1,0,0,0\n", "row 4: repeated waypoint: the same as row 3"),
    ("fast.csv", HEADER + "0,0,0,0,0\n1,1.5,0,0,0\n", "between row 2 and row 3, t = 0.50 s: limits cannot be met: "),
]


@pytest.mark.parametrize("name, text, words", FILE_ERRORS, ids=[c[0] for c in FILE_ERRORS])
def test_each_bad_path_file_is_one_named_line_and_exit_2(capsys, tmp_path, name, text, words):
    f = write(tmp_path, name, text)
    code, line = run_cli(capsys, "compare", "--config", str(_path_config(tmp_path, f)), "--methods", "pd")
    assert code == 2 and f"path.file: {f} " in line.replace(f"{f}:", f"{f} ") and words in line, line


def test_times_too_uneven_to_compute_are_refused_not_flown_off_the_waypoints():
    """1 ms segments next to 100 s ones, no limits: the long segments' polynomials cancel terms
    of 1e15; the curve would miss a waypoint by centimetres, so the build refuses it."""
    w = waypoints([[t, math.sin(1.3 * i), 0, 0, 0] for i, t in enumerate([0, 0.001, 0.002, 100, 100.001, 200])])
    with pytest.raises(P.IllConditioned, match="row 5: path cannot be computed accurately: the curve passes"):
        P.build(w, P.PathLimits(math.inf, math.inf, 0.0, math.inf))
    with pytest.raises(P.LimitsUnmet):  # with any limit a config allows, the limits refuse it first
        P.build(w, P.PathLimits(20.0, 50.0, 0.0, 10.0))


@pytest.mark.parametrize("command", [["fly", "--connect", "udpin:127.0.0.1:9"], ["sim"], ["compare"]])
def test_fly_sim_and_compare_refuse_a_bad_path_before_flying(capsys, tmp_path, command):
    """--path goes through the config's validation in every command, before any connection or
    vehicle process (udpin:127.0.0.1:9 is never reached)."""
    f = write(tmp_path, "times.csv", FILE_ERRORS[0][1])
    extra = [] if command[0] == "compare" else ["--log-dir", str(tmp_path / "run")]
    code, line = run_cli(capsys, *command, "--path", str(f), *extra)
    assert code == 2 and f"{f} row 4: non-increasing times" in line, line
    assert not (tmp_path / "run").exists()


def test_a_missing_unreadable_or_absent_path_file(capsys, tmp_path):
    code, line = run_cli(capsys, "compare", "--config", str(_path_config(tmp_path, tmp_path / "none.csv")))
    assert code == 2 and "none.csv: unreadable path file: no such file" in line, line
    code, line = run_cli(capsys, "compare", "--config", str(_path_config(tmp_path, tmp_path)))
    assert code == 2 and "unreadable path file: not a regular file" in line, line
    (tmp_path / "latin.csv").write_bytes(b"x,y,z\n\xe9,0,0\n")
    code, line = run_cli(capsys, "compare", "--config", str(_path_config(tmp_path, tmp_path / "latin.csv")))
    assert code == 2 and "unreadable path file: not UTF-8 text" in line, line
    cfg = write_config(tmp_path / "nofile.toml", scenario={"trajectory": "path"})
    code, line = run_cli(capsys, "compare", "--config", str(cfg))
    assert code == 2 and "path.file: missing" in line, line


def test_a_curve_outside_the_bounds_is_refused_though_its_waypoints_are_inside(capsys):
    """The square's corners alone (every waypoint 0.7 m inside the bounds): the least-snap curve
    through them swings about a metre out; named, with the segment and the remedy."""
    code, line = run_cli(capsys, "compare", "--path", str(SQUARE), "--methods", "pd")
    assert code == 2 and "bounds: the trajectory spans [-2.696, 2.541] m on x" in line, line
    assert f"path outside the bounds: {SQUARE} between row 8 and row 9" in line
    assert 'or set path.at_waypoints = "stop"' in line
    stop = {
        "path": {"file": str(SQUARE), "at_waypoints": "stop"},
        "scenario": {"trajectory": "path", "duration_s": 40.0},
    }
    assert config.load(PAPER, None, stop).reference.position_extent(0.0, 40.0)[1][0] == pytest.approx(1.5)


def test_a_path_closer_to_a_bound_than_the_barriers_margin_is_refused(capsys, tmp_path):
    """Inside the bounds but within the barrier's margin (96 mm for best's x gains at 100 Hz)."""
    f = write(tmp_path, "near.csv", "x,y,z,yaw\n0,0,0,0\n2.15,0,0,0\n0,0,0,0\n")
    code, line = run_cli(capsys, "compare", "--config", str(_path_config(tmp_path, f)), "--preset", "best")
    assert code == 2 and "trajectory: x comes within 50 mm of its upper bound 2.2 m" in line, line
    assert f"path within the barrier's margin: {f} between row" in line


def test_limits_the_vehicle_cannot_meet(capsys, tmp_path):
    """The path's own thrust vector must fit limits.max_tilt_deg / thrust: a 1 m/s^2 path needs
    5.7 deg of tilt; a 5 deg tilt limit cannot fly it."""
    f = write(tmp_path, "p.csv", "x,y,z\n0,0,0\n1.5,0,0\n")
    cfg = write_config(
        tmp_path / "c.toml",
        scenario={"trajectory": "path", "duration_s": 20.0},
        path={"file": str(f)},
        limits={"max_tilt_deg": 5.0},
    )
    code, line = run_cli(capsys, "compare", "--config", str(cfg))
    assert code == 2 and "limits cannot be met: flying the path alone needs a tilt of 5.7" in line, line
    assert "above limits.max_tilt_deg (5 deg)" in line
    slow = _path_config(tmp_path, f, max_jerk_m_s3=0.0, max_speed_m_s=0.01, max_acceleration_m_s2=0.01)
    f.write_text("x,y,z\n0,0,0\n1.5,0,0\n" + "".join(f"{(-1) ** k * 1.5},0,0\n" for k in range(1, 31)))
    code, line = run_cli(capsys, "compare", "--config", str(slow))
    assert code == 2 and "limits cannot be met: at these limits the path would last" in line, line


def test_the_path_file_is_relative_to_the_config_and_made_absolute(tmp_path, monkeypatch):
    """Loaded from elsewhere (as `offboard sim`'s vehicle process is), the preset's relative
    path.file still names configs/paths/slalom.csv, and the tables keep it absolute."""
    monkeypatch.chdir(tmp_path)
    cfg = config.load(PAPER, "path")
    assert cfg.tables["path"]["file"] == str(SLALOM)
    assert isinstance(cfg.reference, P.PathReference) and cfg.reference.source == str(SLALOM)


def test_toml_and_csv_files_of_the_same_waypoints_give_the_same_path(tmp_path):
    csv = write(tmp_path, "s.csv", "t,x,y,z,yaw\n" + "\n".join(",".join(map(str, r)) for r in _TIMED_ROWS) + "\n")
    a = P.build(read_waypoints(csv), LIMITS)
    b = P.build(read_waypoints(TIMED), LIMITS)
    assert a.knots_s == b.knots_s and a.waypoints == b.waypoints
    assert np.array_equal(a.coeffs, b.coeffs)


_TIMED_ROWS = [
    (0.0, 0.0, 0.0, 0.0, 0),
    (4.0, -1.2, -1.0, 0.0, 0),
    (8.0, -0.75, 0.8, 0.4, 30),
    (12.0, 0.0, -0.8, 0.8, -30),
    (16.0, 0.75, 0.8, 0.4, 30),
    (20.0, 1.2, -1.0, 0.0, 0),
    (24.0, 0.0, 0.0, 0.0, 0),
]


# ---- flown -------------------------------------------------------------------------------------


def _tripled(cfg: Config) -> dict:
    keys = ("force_disturbance_bias_n", "force_disturbance_amplitude_n", "torque_disturbance_bias_n_m")
    return {k: [3 * x for x in cfg.tables["plant"][k]] for k in (*keys, "torque_disturbance_amplitude_n_m")}


def test_the_example_path_flown_in_process_with_the_papers_disturbances_tripled():
    """configs/paper.toml [presets.path] (the slalom, best's gains), Method 1, the disturbances
    tripled: no bound crossed, and the tracking as measured (RMS 0.13 mm for t >= 10 s; worst
    6.0 mm, at 0.14 s, the start's transient; benchmarks/plot_path.py draws it)."""
    cfg = config.load(PAPER, "path")
    cfg = config.load(PAPER, "path", {"plant": _tripled(cfg)})
    r = run(cfg, Method.ADAPTIVE)
    assert not r.diverged, r.divergence_reason
    m = table2(r.record, cfg.bounds, diverged=r.diverged)
    assert m["bound_violation"] is False
    pos = np.stack([r.record.column(c) for c in "xyz"], 1)
    assert (pos > np.array(cfg.bounds.lower_m)).all() and (pos < np.array(cfg.bounds.upper_m)).all()
    assert m["rms_position_error_m"] < 0.25e-3
    err = np.stack([r.record.column(c) - r.record.column(c + "_d") for c in "xyz"], 1)
    assert np.abs(err).max() < 8e-3
    assert pos[:, 0].max() > 1.7  # it flew the whole slalom (the outer gates' overshoot: 1.77 m)


def test_the_compensated_loop_flies_a_path_through_px4_sihs_identified_inner_loop(tmp_path):
    """[compensation] differences the reference's acceleration for its jerk (the lag step, the
    feed-forward): on a path that is the spline's jerk, continuous at the waypoints. PX4 SIH's
    identified loop (100 ms delay, 150 ms lag) in-process, preset figure-eight-compensated, a 1 m
    hop and back: no bound crossed, RMS 9.0 mm, worst 36 mm (at 0.2 s, the start's transient)."""
    f = write(tmp_path, "hop.csv", "x,y,z,yaw\n0,0,2,0\n1.0,0.5,2.3,45\n0,0,2,0\n")
    over = {"scenario": {"trajectory": "path", "duration_s": 8.0}, "path": {"file": str(f)}}
    cfg = config.load(ROOT / "configs" / "px4-sih.toml", "figure-eight-compensated", over)
    assert cfg.compensation is not None
    r = run(cfg, Method.ADAPTIVE)
    assert not r.diverged, r.divergence_reason
    assert table2(r.record, cfg.bounds, diverged=r.diverged)["bound_violation"] is False
    err = np.linalg.norm(np.stack([r.record.column(c) - r.record.column(c + "_d") for c in "xyz"], 1), axis=1)
    assert np.sqrt(np.mean(err**2)) < 0.015 and err.max() < 0.06
    assert r.record.column("x").max() > 0.95


def test_offboard_sim_flies_a_path_file_in_loopback(tmp_path, monkeypatch, capsys):
    """A short untimed path (a 1 m hop and back, 6.3 s) through `offboard sim --path`, PX4,
    lockstep (the runner in this process, the vehicle in its own): flown to the end with no bound
    crossed, as in-process, and the summary says which path."""
    f = write(tmp_path, "hop.csv", "x,y,z,yaw\n0,0,0,0\n1.0,0.5,0.3,45\n0,0,0,0\n")
    assert P.build(read_waypoints(f), LIMITS).end_s < 6.5
    cfg = write_config(tmp_path / "c.toml", scenario={"duration_s": 7.0})
    monkeypatch.chdir(tmp_path)  # --path is relative to where the command runs
    monkeypatch.setattr(
        "offboard.records.plots.write_plots", lambda *a, **k: []
    )  # half this test's time; not its point
    args = ["sim", "--config", str(cfg), "--path", "hop.csv", "--log-dir", "run", "--json", "out.json", "--quiet"]
    assert offboard_cli.main(args) == 0, capsys.readouterr().err[-3000:]
    doc = json.loads((tmp_path / "out.json").read_text())
    assert doc["outcome"] == "completed" and doc["preset"] == "best"
    assert doc["path"] == {
        "file": str(f),
        "waypoints": 3,
        "timed": False,
        "at_waypoints": "pass",
        "end_s": doc["path"]["end_s"],
    }
    assert 6.0 < doc["path"]["end_s"] < 6.5
    flight, ref = doc["metrics"], doc["in_process"]
    assert flight["bound_violation"] is False
    assert flight["max_abs_position_m"][0] == pytest.approx(1.0, abs=0.01)
    for axis in range(3):
        assert abs(flight["max_abs_position_m"][axis] - ref["max_abs_position_m"][axis]) < 0.005
    header = (tmp_path / "run" / "flight.csv").read_text().splitlines()
    cols = header[0].split(",")
    last = dict(zip(cols, header[-1].split(",")))
    assert float(last["x_d"]) == pytest.approx(0.0, abs=1e-9)  # the path's end, held


# ---- hostile files -----------------------------------------------------------------------------

_cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(10**30), max_value=10**30),
    st.sampled_from(["", "nan", "1e400", "-0", "1_0", '"3"', "x", "0x10", " 2 "]),
)
_csv_text = st.tuples(
    st.lists(st.sampled_from(["t", "x", "y", "z", "yaw", "T", "q", ""]), min_size=0, max_size=6),
    st.lists(st.lists(_cells, min_size=0, max_size=6), max_size=8),
    st.sampled_from(["", "# c\n", "\n\n", '"', "\x00"]),
).map(lambda a: a[2] + ",".join(a[0]) + "\n" + "\n".join(",".join(map(str, r)) for r in a[1]) + "\n")


@settings(max_examples=100, deadline=None)
@given(_csv_text, st.booleans())
def test_random_csv_files_give_a_path_or_a_named_error(tmp_path_factory, text, stop):
    f = tmp_path_factory.mktemp("p") / "p.csv"
    f.write_text(text)
    try:
        ref = P.build(read_waypoints(f), LIMITS, stop=stop)
    except P.PathError as exc:
        assert str(exc).startswith(str(f)) and "\n" not in str(exc)
        return
    assert all(math.isfinite(x) for x in ref.sample(0.5 * ref.end_s).pos_enu_m)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.sampled_from(["t", "x", "y", "z", "yaw"]), max_size=5),
    st.lists(st.one_of(st.lists(_cells, max_size=5), _cells), max_size=6),
)
def test_random_toml_files_give_a_path_or_a_named_error(tmp_path_factory, columns, rows):
    f = tmp_path_factory.mktemp("p") / "p.toml"
    f.write_text(dump_toml({"columns": columns, "waypoints": rows}) if _spellable(rows) else "columns = 3\n")
    try:
        P.build(read_waypoints(f), LIMITS)
    except P.PathError as exc:
        assert "\n" not in str(exc)


def _spellable(rows) -> bool:
    try:
        dump_toml({"w": rows})
    except (TypeError, ValueError):
        return False
    return all(
        not (isinstance(x, float) and not math.isfinite(x)) for r in rows for x in (r if isinstance(r, list) else [r])
    )
