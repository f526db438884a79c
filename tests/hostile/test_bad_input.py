"""Issue 9, item 2: bad input gives one line on stderr and exit 2, never a traceback, a hang or
lost records. Each case the adversarial pass found, in-process where it can be (fast), in a
process where the process is the point (the vehicle's SIGTERM, `offboard sim`'s child); then
the ranges of every numeric key, and random TOML documents and values thrown at the loader."""

from __future__ import annotations

import dataclasses
import errno
import glob
import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from runner_support import PAPER, ROOT, dump_toml, run_cli

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.config.feasibility import check_above_ground
from offboard.config.schema import RANGES, SCHEMA
from offboard.control.outer_loop import Method

pytestmark = pytest.mark.timeout(60)
UNREACHABLE = "udpin:127.0.0.1:9"  # never reached: every case here is refused before connecting


def base_config(path: Path, **sections) -> Path:
    """paper.toml's base tables with its `best` preset folded in (no presets: the paper's printed
    gains alone cannot hold the bounds and are refused), the given tables updated key by key."""
    with open(PAPER, "rb") as fh:
        doc = tomllib.load(fh)
    for section, values in doc["presets"]["best"].items():
        doc[section].update(values)
    doc.pop("presets"), doc.pop("default_preset")
    for section, values in sections.items():
        doc[section].update(values)
    path.write_text(dump_toml(doc))
    return path


# ---- the config file itself ---------------------------------------------------------------------


def test_a_directory_as_the_config(capsys, tmp_path):
    code, line = run_cli(capsys, "compare", "--config", str(tmp_path))
    assert code == 2 and "not a regular file" in line, line


def test_a_non_utf8_config(capsys, tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(PAPER.read_bytes().replace(b"# The paper", b"# The p\xe4per"))
    code, line = run_cli(capsys, "compare", "--config", str(bad))
    assert code == 2 and "not UTF-8" in line, line


def test_an_integer_too_large_for_a_float(capsys, tmp_path):
    path = base_config(tmp_path / "big.toml")
    path.write_text(path.read_text().replace("duration_s = 50.0", "duration_s = 1" + "0" * 400))
    code, line = run_cli(capsys, "compare", "--config", str(path))
    assert code == 2 and "scenario.duration_s: too large" in line, line


def test_a_fifo_as_the_config_does_not_block(capsys, tmp_path):
    fifo = tmp_path / "config.toml"
    os.mkfifo(fifo)  # opening it for reading would wait for a writer forever
    code, line = run_cli(capsys, "compare", "--config", str(fifo))
    assert code == 2 and "not a regular file" in line, line


@pytest.mark.parametrize(
    "text, words",
    [
        ("presets = 3\n", "presets: expected a table"),
        ('presets = "best"\n', "presets: expected a table"),
        ("default_preset = [1]\n", "default_preset: expected a preset's name"),
        ("[presets]\nbest = 1\n", "presets.best: expected a table"),
    ],
)
def test_a_preset_that_is_not_a_table(capsys, tmp_path, text, words):
    path = base_config(tmp_path / "p.toml")
    path.write_text(text + path.read_text())
    code, line = run_cli(capsys, "compare", "--config", str(path))
    assert code == 2 and words in line, line


# ---- values: bounded work, physical ranges ---------------------------------------------------------


def test_a_huge_duration_is_refused_at_once(capsys, tmp_path):
    path = base_config(tmp_path / "d.toml", scenario={"duration_s": 1e9})
    t0 = time.process_time()  # the work this process did: a loaded machine's other work is not counted
    code, line = run_cli(capsys, "compare", "--config", str(path))
    assert code == 2 and "scenario.duration_s: must be <= 3600" in line, line
    assert time.process_time() - t0 < 2.0


def test_the_longest_duration_validates_in_bounded_time(tmp_path):
    """The range bounds validation's sampling of the reference (3600 s / 0.01 s samples)."""
    path = base_config(tmp_path / "d.toml", scenario={"duration_s": RANGES["scenario.duration_s"][1]})
    t0 = time.process_time()  # CPU of this process (1.4 s alone here): the bound is on work, not on the machine's load
    config.load(path)
    assert time.process_time() - t0 < 5.0


def test_fly_duration_beyond_the_range_is_refused(capsys):
    code, line = run_cli(capsys, "fly", "--connect", UNREACHABLE, "--duration", "1e9")
    assert code == 2 and "--duration must be at most 3600 s" in line, line


@pytest.mark.parametrize(
    "section, values, words",
    [
        ("rates", {"outer_hz": 1e6, "inner_hz": 1e9, "plant_hz": 1e9}, "rates.outer_hz: must be <= 1000"),
        ("vehicle", {"max_thrust_n": 1e-9}, "vehicle.max_thrust_n: must be >= 0.1"),
        ("position", {"k1": [1e6, 1e6, 1e6]}, "position.k1: must be <= 1000"),
        ("attitude", {"k3": 1e9}, "attitude.k3: must be <= 10000"),
        ("limits", {"max_tilt_deg": 89.5}, "limits.max_tilt_deg: must be <= 89"),
        ("vehicle", {"home_lat_deg": 91.0}, "vehicle.home_lat_deg: must be <= 90"),
    ],
)
def test_values_outside_their_physical_range(capsys, tmp_path, section, values, words):
    path = base_config(tmp_path / "r.toml", **{section: values})
    code, line = run_cli(capsys, "compare", "--config", str(path))
    assert code == 2 and words in line, line


def test_every_numeric_key_has_a_finite_range_with_units():
    missing = [
        f"{section}.{name}"
        for section, keys in SCHEMA.items()
        for name, key in keys.items()
        if key.kind in ("float", "vec3", "int") and not (math.isfinite(key.minimum) and math.isfinite(key.maximum))
    ]
    assert missing == []
    undocumented = [
        f"{section}.{name}"
        for section, keys in SCHEMA.items()
        for name, key in keys.items()
        if key.kind in ("float", "vec3") and "range" in key.doc and key.doc.startswith("range")
    ]
    assert undocumented == []  # a doc that is only the range says nothing of the key's unit


def test_no_range_refuses_a_shipped_preset():
    """Nor does the ground (issue 17: test_ground.py): every shipped preset flies above it."""
    for path in sorted(glob.glob(str(ROOT / "configs" / "*.toml"))):
        with open(path, "rb") as fh:
            presets = tomllib.load(fh).get("presets", {})
        for name in (None, *presets):
            cfg = config.load(path, name)
            check_above_ground(cfg, cfg.duration_s)


# ---- the vehicle ---------------------------------------------------------------------------------


def vehicle_process(cfg_path: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "sim", "--personality", "px4", "--config", str(cfg_path), "--status-interval", "0"]
        + ["--udp-bind", "127.0.0.1:0", "--udp-target", "127.0.0.1:9", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=ROOT,
    )


def test_the_vehicle_at_its_highest_rates_stops_on_sigterm(tmp_path):
    """The most work per second the ranges allow (10 kHz plant, a 1 kHz loop it cannot keep up
    with): SIGTERM still ends it within a second."""
    hi = {k: RANGES[f"rates.{k}"][1] for k in ("outer_hz", "inner_hz", "plant_hz")}
    proc = vehicle_process(base_config(tmp_path / "fast.toml", rates=hi), "--spawn", "hover")
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("vehicle"), line
        time.sleep(1.0)  # serving, behind its pace
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        assert time.monotonic() - t0 < 1.0
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


def test_the_vehicle_refuses_a_thrust_that_cannot_lift_it(tmp_path):
    weight_n = 1.6 * 9.8  # paper.toml's plant
    proc = vehicle_process(base_config(tmp_path / "weak.toml", vehicle={"max_thrust_n": 0.9 * weight_n}))
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 2, out
    assert "Traceback" not in out
    last = out.strip().splitlines()[-1]
    assert "refusing to start" in last and "cannot lift the plant's weight 15.7 N" in last, last


def test_offboard_sim_reports_the_vehicles_refusal_as_a_config_error(tmp_path):
    weak = base_config(tmp_path / "weak.toml", vehicle={"max_thrust_n": 10.0})
    proc = subprocess.run(
        [sys.executable, "-m", "offboard_cli", "sim", "--config", str(weak), "--log-dir", str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot lift" in lines[0], lines


# ---- the in-process comparison: a divergence, never an exception ------------------------------------


def test_a_numerical_failure_in_the_law_is_a_reported_divergence(monkeypatch):
    import sim.closed_loop as closed_loop

    real = closed_loop.outer_law

    def overflowing_law(cfg, params):
        step = real(cfg, params)

        def wrapped(t, state, adaptive, dt):
            if t >= 0.5:
                raise OverflowError("math range error")
            return step(t, state, adaptive, dt)

        return wrapped

    monkeypatch.setattr(closed_loop, "outer_law", overflowing_law)
    cfg = dataclasses.replace(config.load(), duration_s=1.0)
    res = closed_loop.run(cfg, Method.ADAPTIVE)
    assert res.diverged and res.diverged_at_s == pytest.approx(0.5)
    assert "numerical failure in the law (OverflowError" in res.divergence_reason
    assert len(res.record) > 0  # the flight up to it is kept


def test_a_numerical_failure_in_the_plant_is_a_reported_divergence(monkeypatch):
    import sim.closed_loop as closed_loop

    def advance(self, cmd, dt):
        raise OverflowError("math range error")

    monkeypatch.setattr(closed_loop.Airframe, "advance", advance)
    res = closed_loop.run(dataclasses.replace(config.load(), duration_s=1.0), Method.PD)
    assert res.diverged and "numerical failure in the plant" in res.divergence_reason


def test_the_largest_gains_diverge_as_a_report(tmp_path):
    """The gains at the top of their ranges: the config refuses them for the barrier law (its
    sampled loop is unstable everywhere, offboard/control/barrier_margin.py); flown anyway (the
    margin unchecked), the study reports a divergence, it does not raise."""
    top = {k: RANGES[f"position.{k}"][1] for k in ("k1", "k2")}
    att = {k: RANGES[f"attitude.{k}"][1] for k in ("k3", "k4")}
    path = base_config(tmp_path / "g.toml", position=top, attitude=att, scenario={"duration_s": 2.0})
    with pytest.raises(ConfigError, match="sampled loop on x is stable nowhere"):
        config.load(path)
    cfg = config.load(path, barrier_law=False)
    from sim.closed_loop import run

    res = run(cfg, Method.ADAPTIVE)
    assert res.diverged and res.divergence_reason


# ---- the link and the records: refused before connecting, let alone arming ------------------------


def test_serial_pointing_at_a_regular_file(capsys, tmp_path):
    regular = tmp_path / "ttyFAKE"
    regular.write_text("")
    code, line = run_cli(capsys, "fly", "--connect", f"serial:{regular}:57600", "--log-dir", str(tmp_path / "l"))
    assert code == 2 and "is a regular file, not a serial device" in line, line
    assert not (tmp_path / "l").exists()  # refused before anything was written


def test_serial_to_a_missing_device(capsys, tmp_path):
    code, line = run_cli(capsys, "fly", "--connect", "serial:/dev/ttyNOSUCH9:57600", "--log-dir", str(tmp_path))
    assert code == 2 and "No such file or directory" in line, line


def test_a_log_dir_that_is_a_file(capsys, tmp_path):
    f = tmp_path / "file"
    f.write_text("")
    code, line = run_cli(capsys, "fly", "--connect", UNREACHABLE, "--log-dir", str(f))
    assert code == 2 and "exists and is not a directory" in line, line
    code, line = run_cli(capsys, "fly", "--connect", UNREACHABLE, "--log-dir", str(f / "below"))
    assert code == 2 and "cannot create it" in line, line


def test_a_log_dir_on_a_read_only_file_system(capsys, tmp_path, monkeypatch):
    """EROFS shows only when writing (and root ignores permission bits): the check writes a
    probe file, so a read-only file system is refused before connecting."""
    import tempfile

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "TemporaryFile", read_only)
    code, line = run_cli(capsys, "fly", "--connect", UNREACHABLE, "--log-dir", str(tmp_path / "l"))
    assert code == 2 and "cannot write there: Read-only file system" in line, line


def test_a_log_dir_where_nothing_can_be_written(capsys):
    code, line = run_cli(capsys, "fly", "--connect", UNREACHABLE, "--log-dir", "/proc")
    assert code == 2 and "--log-dir /proc: cannot write there" in line, line


def test_json_pointing_at_a_directory_is_refused_before_flying(capsys, tmp_path):
    t0 = time.monotonic()
    code, line = run_cli(capsys, "fly", "--connect", UNREACHABLE, "--json", str(tmp_path), "--log-dir", str(tmp_path))
    assert code == 2 and f"--json {tmp_path}: is a directory" in line, line
    assert time.monotonic() - t0 < 2.0  # not after a connection timeout, let alone a flight
    code, line = run_cli(capsys, "sim", "--json", str(tmp_path), "--log-dir", str(tmp_path / "s"))
    assert code == 2 and "is a directory" in line, line


def test_json_below_a_file(capsys, tmp_path):
    f = tmp_path / "file"
    f.write_text("")
    code, line = run_cli(
        capsys, "fly", "--connect", UNREACHABLE, "--json", str(f / "s.json"), "--log-dir", str(tmp_path)
    )
    assert code == 2 and "is not a directory" in line, line


def test_offboard_sim_with_a_relative_config(tmp_path):
    """The vehicle child runs in the repository's root: a relative --config must reach it resolved."""
    base_config(tmp_path / "mine.toml", scenario={"duration_s": 2.0})
    proc = subprocess.run(
        [sys.executable, "-m", "offboard_cli", "sim", "--config", "mine.toml", "--log-dir", "run", "--quiet"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=90,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert proc.returncode == 0, proc.stderr
    assert "flight: completed" in proc.stdout
    assert (tmp_path / "run" / "flight.csv").is_file() and (tmp_path / "run" / "summary.json").is_file()


# ---- random documents and values at the loader ------------------------------------------------------

toml_scalars = st.one_of(
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.text(max_size=8),
    st.lists(st.floats(allow_nan=False, width=32), max_size=4),
)


def _paper_doc() -> dict:
    with open(PAPER, "rb") as fh:
        return tomllib.load(fh)


def _numeric_keys() -> list[tuple[str, str]]:
    return [(s, k) for s, keys in SCHEMA.items() for k, key in keys.items() if key.kind in ("float", "vec3", "int")]


@settings(max_examples=150, deadline=None)
@given(st.sampled_from(_numeric_keys()), toml_scalars)
def test_random_values_at_the_loader(tmp_path_factory, where, value):
    """Any value for any numeric key of the paper's base tables: a Config or a ConfigError, fast."""
    section, name = where
    doc = _paper_doc()
    doc.pop("presets"), doc.pop("default_preset")
    doc.setdefault(section, {})[name] = value
    _expect_config_or_error(lambda: config.load(PAPER, None, {section: {name: value}}))
    path = tmp_path_factory.mktemp("v") / "c.toml"
    try:
        path.write_text(dump_toml(doc))
    except (ValueError, TypeError):  # a value the test's writer cannot spell in TOML (nan, inf)
        return
    _expect_config_or_error(lambda: config.load(path))


toml_text = st.one_of(
    st.text(max_size=200),
    st.lists(
        st.sampled_from(
            [
                "[scenario]",
                "[presets.x]",
                "presets = 1",
                "default_preset = 'x'",
                "[[scenario]]",
                "duration_s = 1e400",
                "duration_s = 99999999999999999999",
                "a = {b = {c = {}}}",
                'x = "\\u0000"',
                "k1 = [1, 2]",
                "[presets.x.presets]",
                "extends = 'x'",
                "= 3",
                "[bounds]\nlower_m = 'a'",
            ]
        ),
        max_size=8,
    ).map("\n".join),
)


@settings(max_examples=200, deadline=None)
@given(toml_text, st.binary(max_size=40))
def test_random_documents_at_the_loader(tmp_path_factory, text, junk):
    path = tmp_path_factory.mktemp("d") / "c.toml"
    path.write_text(text)
    _expect_config_or_error(lambda: config.load(path))
    path.write_bytes(junk)
    _expect_config_or_error(lambda: config.load(path))


def _expect_config_or_error(load) -> None:
    t0 = time.perf_counter()
    try:
        load()
    except ConfigError as exc:
        assert str(exc) and "\n" not in str(exc).strip()
    assert time.perf_counter() - t0 < 2.0
