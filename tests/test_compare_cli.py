"""`offboard compare` end to end as a user runs it (short flights via --set)."""

import json
import subprocess
import sys

import pytest

from offboard_cli import main


def test_compare_writes_json_records_and_plots(tmp_path, capsys):
    code = main(
        [
            "compare",
            "--preset",
            "retuned",
            "--set",
            "scenario.duration_s=12",
            "--json",
            str(tmp_path / "m.json"),
            "--record",
            str(tmp_path / "rec"),
            "--plots",
            str(tmp_path / "p"),
        ]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "Proposed adaptive (Method 1)" in out and "PD control (Method 3)" in out
    doc = json.loads((tmp_path / "m.json").read_text())
    assert doc["preset"] == "retuned" and doc["config"].endswith("paper.toml")
    assert set(doc["runs"]) == {"adaptive", "non_adaptive", "pd"}
    keys = {
        "diverged",
        "diverged_at_s",
        "bound_violation",
        "max_abs_position_m",
        "steady_state_error_m",
        "steady_state_yaw_error_rad",
        "settling_time_s",
        "rms_position_error_m",
        "wall_time_s",
        "record",
    }
    for run in doc["runs"].values():
        assert keys <= set(run)
        assert len(run["max_abs_position_m"]) == 3 and len(run["steady_state_error_m"]) == 3
        with open(run["record"]) as fh:
            header = fh.readline().strip().split(",")
        for col in ("t", "x", "y", "z", "x_d", "y_d", "z_d", "psi", "psi_d", "U1", "U2", "U3", "U4", "eta_p_x"):
            assert col in header
    pngs = sorted(p.name for p in (tmp_path / "p").glob("*.png"))
    assert pngs == ["adaptive.png", "attitude.png", "errors.png", "inputs.png", "path_3d.png", "position.png"]
    assert all((tmp_path / "p" / n).stat().st_size > 10_000 for n in pngs)


def test_diverging_preset_is_reported_not_raised(tmp_path, capsys):
    # reported in the row and the JSON (written first), and by the exit code of a run that ended early
    assert main(["compare", "--preset", "paper", "--methods", "adaptive", "--json", str(tmp_path / "m.json")]) == 5
    run = json.loads((tmp_path / "m.json").read_text())["runs"]["adaptive"]
    assert run["diverged"] and run["diverged_at_s"] < 1.0 and run["settling_time_s"] is None
    assert run["outcome"] == "diverged" and run["ended"].startswith("diverged at 0.06 s")
    captured = capsys.readouterr()
    assert "diverged at" in captured.out
    assert captured.err.strip().splitlines()[-1].startswith("offboard compare: adaptive: diverged at 0.06 s")


@pytest.mark.parametrize(
    "argv, message",
    [
        (["compare", "--preset", "nope"], "no preset 'nope'"),
        (["compare", "--methods", "lqr"], "unknown method 'lqr'"),
        (["compare", "--set", "position.k1=0"], "position.k1: must be > 0"),
        (["compare", "--config", "/nonexistent.toml"], "no such config file"),
    ],
)
def test_bad_input_is_one_line_and_no_traceback(argv, message):
    p = subprocess.run([sys.executable, "-m", "offboard_cli", *argv], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert message in p.stderr
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_help_lists_the_subcommands():
    p = subprocess.run([sys.executable, "-m", "offboard_cli", "--help"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "compare" in p.stdout


def test_a_reader_that_leaves_early_is_no_traceback():
    # `offboard compare | head -1`: the pipe closes while the table is printed
    p = subprocess.Popen(
        [sys.executable, "-m", "offboard_cli", "compare", "--methods", "pd", "--set", "scenario.duration_s=2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout is not None and p.stderr is not None
    p.stdout.readline()
    p.stdout.close()
    err = p.stderr.read()
    assert p.wait(timeout=120) in (0, 141)
    assert "Traceback" not in err and "BrokenPipeError" not in err
