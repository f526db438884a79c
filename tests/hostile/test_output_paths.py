"""Issue 17: hostile output paths. Every output option of every subcommand (`--json`, `--record`,
`--plots`, `--plot`, `--out`, `--log-dir`, `--signing-state`) given a directory, a path below a
regular file, a FIFO, /dev/full, a deep path that does not exist yet, a name with a control
character, non-ASCII and non-UTF-8 names, a name too long for the file system, somewhere nothing
can be written (/proc, a read-only file system): refused up front with one line naming the option
and the path, exit 2, and nothing started (no connection, no simulated vehicle, no flight, no
campaign, no analysis), or accepted and the command goes on to its work (stopped there by a
sentinel). Then a write that fails later (ENOSPC, injected where the atomic writer renames its
temporary file, and once on a real full tmpfs): one line naming the file, exit 7, whatever else
could be written is, and no half file is left.

All in-process (offboard_cli.main) except the real full disk, which needs its own mount namespace.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from runner_support import PAPER, ROOT

import offboard_cli
from offboard.command.output_paths import WRITE_FAILED, shown

pytestmark = pytest.mark.timeout(120)

UNREACHABLE = "udpin:127.0.0.1:9"  # never reached: a sentinel stops every run before it connects
FIXTURE = ROOT / "tests" / "data" / "px4-sih" / "runner-figure-eight"  # flight.csv + second-link.tlog
AP_TLOG = ROOT / "tests" / "data" / "ardupilot-sitl" / "runner-figure-eight" / "flight-identify.tlog"
KEY = "42" * 32


class Started(Exception):
    """Raised by a sentinel where the command's work would begin: the output paths were accepted."""


def _started(*args, **kwargs):
    raise Started()


def _patch_sentinels(mp: pytest.MonkeyPatch) -> None:
    """Where each subcommand's work begins (connecting, starting the simulated vehicle, flying
    in-process, analysing, fitting, serving): raise Started there."""
    import offboard.fleet.formation
    import offboard.identification.series
    import offboard.link.link
    import offboard.records.analysis
    import offboard.records.report
    import offboard_cli.analyze
    import offboard_cli.campaign
    import offboard_cli.compare
    import sim.campaign.run
    import sim.vehicle
    import sim.vehicle_process

    mp.setattr(offboard.link.link, "Link", _started)  # fly, identify --connect
    mp.setattr(offboard.fleet.formation, "FleetBoard", _started)  # fleet, sim --vehicles (after the checks)
    mp.setattr(sim.vehicle_process.SimVehicle, "start", _started)  # sim, sim --vehicles
    mp.setattr(offboard_cli.compare, "_fly", _started)
    mp.setattr(sim.campaign.run, "run_campaign", _started)  # the commands import their machinery when they run
    mp.setattr(offboard.records.analysis, "analyze_inputs", _started)
    mp.setattr(offboard.records.report, "write_report", _started)
    mp.setattr(offboard.identification.series, "read_tlog", _started)  # identify imports it when it runs
    mp.setattr(sim.vehicle, "Vehicle", _started)  # offboard vehicle


# option -> (what it names, argv with the hostile path p; `log` a scratch log directory)
def cases(log: str) -> dict[str, tuple[str, object]]:
    fleet = ["fleet", "--connect", UNREACHABLE, "--connect", "udpin:127.0.0.1:10"]
    return {
        "fly --json": ("file", lambda p: ["fly", "--connect", UNREACHABLE, "--log-dir", log, "--json", p]),
        "fly --log-dir": ("dir", lambda p: ["fly", "--connect", UNREACHABLE, "--log-dir", p]),
        "sim --json": ("file", lambda p: ["sim", "--log-dir", log, "--json", p]),
        "sim --log-dir": ("dir", lambda p: ["sim", "--log-dir", p]),
        "sim --vehicles --json": (
            "file",
            lambda p: ["sim", "--vehicles", "2", "--free-ports", "--log-dir", log, "--json", p],
        ),
        "sim --vehicles --log-dir": ("dir", lambda p: ["sim", "--vehicles", "2", "--free-ports", "--log-dir", p]),
        "compare --json": ("file", lambda p: ["compare", "--methods", "pd", "--json", p]),
        "compare --record": ("dir", lambda p: ["compare", "--methods", "pd", "--record", p]),
        "compare --plots": ("dir", lambda p: ["compare", "--methods", "pd", "--plots", p]),
        "campaign --out": ("dir", lambda p: ["campaign", str(PAPER), "-n", "1", "--workers", "1", "--out", p]),
        "analyze --json": ("file", lambda p: ["analyze", str(FIXTURE), "--json", p]),
        "report --out": ("file", lambda p: ["report", str(FIXTURE), "--out", p]),
        "identify --out": ("file", lambda p: ["identify", "--from-tlog", str(AP_TLOG), "--out", p]),
        "identify --plot": ("dir", lambda p: ["identify", "--from-tlog", str(AP_TLOG), "--plot", p]),
        "identify --connect --out": (
            "file",
            lambda p: ["identify", "--connect", UNREACHABLE, "--log-dir", log, "--out", p],
        ),
        "identify --connect --plot": (
            "dir",
            lambda p: ["identify", "--connect", UNREACHABLE, "--log-dir", log, "--plot", p],
        ),
        "identify --connect --log-dir": ("dir", lambda p: ["identify", "--connect", UNREACHABLE, "--log-dir", p]),
        "fleet --json": ("file", lambda p: [*fleet, "--log-dir", log, "--json", p]),
        "fleet --log-dir": ("dir", lambda p: [*fleet, "--log-dir", p]),
        "vehicle --signing-state": (
            "file",
            lambda p: ["vehicle", "--personality", "px4", "--signing-key", KEY, "--signing-state", p],
        ),
    }


OPTIONS = sorted(cases("log"))

# kind -> (words of the refusal for a file option, for a directory option); None: accepted
EXPECT: dict[str, tuple[str | None, str | None]] = {
    "directory": ("is a directory", None),
    "regular file": (None, "exists and is not a directory"),
    "below a file": ("is not a directory", "cannot create it"),
    "fifo": ("exists and is not a regular file", "exists and is not a directory"),
    "/dev/full": ("exists and is not a regular file", "exists and is not a directory"),
    "deep, not there yet": (None, None),
    "control character": ("control character", "control character"),
    "not UTF-8": (None, None),
    "/proc": ("cannot write there", "cannot"),
    "name too long": ("longer than", "longer than"),
    "read-only file system": ("Read-only file system", "Read-only file system"),
}
KINDS = sorted(EXPECT)
CONTROL = ("\n", "\r", "\t", "\x1b", "\x7f", "\x85")


def hostile(kind: str, root: Path, name: str, control: str = "\n") -> str:  # noqa: PLR0911 (a kind each)
    """A path of `kind` under `root` (made as the kind says), with `name` as its leaf."""
    if kind == "directory":
        (root / name).mkdir()
        return str(root / name)
    if kind in ("regular file", "below a file"):
        (root / name).write_text("old")
        return str(root / name / "below" / "out.json") if kind == "below a file" else str(root / name)
    if kind == "fifo":
        os.mkfifo(root / name)
        return str(root / name)
    if kind == "/dev/full":
        return "/dev/full"
    if kind == "deep, not there yet":
        return str(root / "a" / "b" / "c" / name)
    if kind == "control character":
        return str(root / f"{name}{control}x")
    if kind == "not UTF-8":
        return str(root / (os.fsdecode(b"\xff\xfe") + name))
    if kind == "/proc":
        return f"/proc/no-such-{len(name)}/{name}"
    if kind == "name too long":
        return str(root / ("x" * 300))
    assert kind == "read-only file system"
    return str(root / name)


def run(capsys, argv: list[str]) -> tuple[int | None, bool, list[str]]:
    """(exit code or None, whether the work started, stderr's lines); never a traceback."""
    started = False
    code: int | None = None
    try:
        code = offboard_cli.main(argv)
    except Started:
        started = True
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    return code, started, err.strip().splitlines()


def _read_only(*args, **kwargs):
    raise OSError(errno.EROFS, os.strerror(errno.EROFS))


def check_case(capsys, root: Path, option: str, kind: str, name: str, control: str = "\n") -> None:
    log = root / "log"
    names, argv_of = cases(str(log))[option]
    refusal = EXPECT[kind][0 if names == "file" else 1]
    if option.endswith("--signing-state") and kind == "regular file":
        refusal = "is not a signing timestamp"  # an existing state file is read first: "old" is none
    path = hostile(kind, root, name, control)
    with pytest.MonkeyPatch.context() as mp:
        _patch_sentinels(mp)
        if kind == "read-only file system":
            mp.setattr(tempfile, "TemporaryFile", _read_only)
        code, started, lines = run(capsys, argv_of(path))  # type: ignore[operator]
    flag = option.split()[-1]
    if refusal is None:
        assert started, (option, kind, path, code, lines)
        return
    assert not started, (option, kind, path)  # nothing connected, started, flown or analysed
    assert code == 2, (option, kind, path, code, lines)
    assert len(lines) == 1, lines  # one line, even when the path holds a newline
    line = lines[0]
    assert f"{flag} " in line and shown(path) in line and refusal in line, (option, kind, line)
    assert not log.exists() or option.endswith("--log-dir")  # refused before the log directory was made


names = st.text(
    alphabet=st.characters(blacklist_categories=("Cs", "Cc"), blacklist_characters="/\\\0"), min_size=1, max_size=20
).filter(lambda s: s not in (".", "..") and not s.startswith("-"))


@settings(max_examples=90, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(OPTIONS), st.sampled_from(KINDS), names, st.sampled_from(CONTROL))
@example(option="vehicle --signing-state", kind="regular file", name="0", control="\n")  # found once in CI's run
def test_hostile_output_paths(capsys, tmp_path_factory, option, kind, name, control):
    """Any output option, any hostile kind, any leaf name: refused up front (exit 2, one line
    naming the option and the path, nothing started) or accepted (the work starts)."""
    check_case(capsys, tmp_path_factory.mktemp("h"), option, kind, name, control)


@pytest.mark.parametrize("option", OPTIONS)
def test_every_option_refuses_the_wrong_kind_of_path(capsys, tmp_path, option):
    """Each option at least once, whatever hypothesis draws: the wrong kind of file, and a path below
    a regular file."""
    wrong = "directory" if cases("log")[option][0] == "file" else "regular file"
    for i, kind in enumerate((wrong, "below a file")):
        root = tmp_path / str(i)
        root.mkdir()
        check_case(capsys, root, option, kind, "w")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("option", ["compare --json", "compare --record", "fly --log-dir"])
def test_every_kind(capsys, tmp_path, option, kind):
    """Every kind at least once, for a file option, a directory made later and one made up front."""
    check_case(capsys, tmp_path, option, kind, "leaf-ü")


def test_the_brief_examples(capsys, tmp_path):
    """The cases of the adversarial pass, by their own words."""
    f = tmp_path / "file"
    f.write_text("")
    for argv, words in [
        (["compare", "--json", str(tmp_path)], f"--json {tmp_path}: is a directory"),
        (["compare", "--record", str(f)], f"--record {f}: exists and is not a directory"),
        (["compare", "--plots", str(f)], f"--plots {f}: exists and is not a directory"),
        (["compare", "--json", str(f / "x")], f"--json {f / 'x'}: {f} is not a directory"),
        (["campaign", str(PAPER), "-n", "1", "--seed", "-1"], "--seed -1: must be 0 to 2**63 - 1"),
        (["campaign", str(PAPER), "-n", "1", "--seed", str(10**29)], f"--seed {10**29}: must be 0 to 2**63 - 1"),
        (["campaign", str(PAPER), "-n", "1", "--out", str(f)], f"--out {f}: exists and is not a directory"),
        (["analyze", str(FIXTURE), "--json", str(tmp_path)], f"--json {tmp_path}: is a directory"),
        (["analyze", str(FIXTURE), "--json", str(FIXTURE / "flight.csv")], "is an input of this command"),
        (["compare", "--json", str(PAPER)], "is an input of this command"),
    ]:
        with pytest.MonkeyPatch.context() as mp:
            _patch_sentinels(mp)
            code, started, lines = run(capsys, argv)
        assert code == 2 and not started and len(lines) == 1 and words in lines[0], (argv, lines)


# ---- a write that fails later: one line naming the file, exit 7, the rest kept ---------------------


def full_disk_for(mp: pytest.MonkeyPatch, *targets: Path) -> None:
    """os.replace (the atomic writer's commit) raises ENOSPC for these targets: their writes fail
    as on a full disk, after the temporary file was written; every other write goes through."""
    real = os.replace
    doomed = {os.path.realpath(t) for t in targets}

    def replace(src, dst, **kw):
        if os.path.realpath(dst) in doomed:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(dst))
        return real(src, dst, **kw)

    mp.setattr(os, "replace", replace)


def no_temporary_files(directory: Path) -> None:
    assert not [p.name for p in directory.rglob(".tmp-*")], "a temporary file was left behind"


COMPARE = ["compare", "--methods", "pd,adaptive", "--engine", "reference", "--set", "scenario.duration_s=1.0"]


@pytest.mark.parametrize("failing", ["json", "record"])
def test_compare_on_a_full_disk(capsys, tmp_path, failing):
    out_json, records = tmp_path / "m.json", tmp_path / "rec"
    doomed = out_json if failing == "json" else records / "best-pd.csv"
    with pytest.MonkeyPatch.context() as mp:
        full_disk_for(mp, doomed)
        code = offboard_cli.main([*COMPARE, "--json", str(out_json), "--record", str(records)])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    assert code == WRITE_FAILED
    last = err.strip().splitlines()[-1]
    flag = "--json" if failing == "json" else "--record"
    assert last == f"offboard compare: the table is above; but not written: {flag} {doomed}: no space left on device"
    assert "| PD control (Method 3)" in out and "| Proposed adaptive (Method 1)" in out  # the table
    assert not doomed.exists()
    if failing == "json":
        assert sorted(p.name for p in records.iterdir()) == ["best-adaptive.csv", "best-pd.csv"]
        assert "metrics:" not in out
    else:
        doc = json.loads(out_json.read_text())
        assert doc["runs"]["pd"]["record"] is None  # not claimed
        assert doc["runs"]["adaptive"]["record"] == str(records / "best-adaptive.csv")
        assert (records / "best-adaptive.csv").read_text().count("\n") > 100
    no_temporary_files(tmp_path)


def test_analyze_json_on_a_full_disk(capsys, tmp_path):
    out_json = tmp_path / "deep" / "a.json"
    with pytest.MonkeyPatch.context() as mp:
        full_disk_for(mp, out_json)
        code = offboard_cli.main(["analyze", str(FIXTURE), "--json", str(out_json)])
    out, err = capsys.readouterr()
    assert code == WRITE_FAILED and "Traceback" not in err
    lines = err.strip().splitlines()
    assert lines == [
        f"offboard analyze: the figures are above; but not written: --json {out_json}: no space left on device"
    ]
    assert "vs the ground truth" in out
    assert not out_json.exists()
    no_temporary_files(tmp_path)


def test_report_on_a_full_disk(capsys, tmp_path):
    page = tmp_path / "deep" / "report.html"
    with pytest.MonkeyPatch.context() as mp:
        full_disk_for(mp, page)
        code = offboard_cli.main(["report", str(FIXTURE), "--out", str(page)])
    out, err = capsys.readouterr()
    assert code == WRITE_FAILED and out == "" and "Traceback" not in err
    assert err.strip().splitlines() == [f"offboard report: not written: --out {page}: no space left on device"]
    assert not page.exists()
    no_temporary_files(tmp_path)


def test_campaign_on_a_full_disk(capsys, tmp_path):
    out = tmp_path / "camp"
    argv = ["campaign", str(PAPER), "-n", "2", "--workers", "1", "--no-plots", "--out", str(out)]
    with pytest.MonkeyPatch.context() as mp:
        full_disk_for(mp, out / "summary.json")
        code = offboard_cli.main([*argv, "--set", "scenario.duration_s=1.0", "--engine", "reference"])
    text, err = capsys.readouterr()
    assert code == WRITE_FAILED and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last == (
        f"offboard campaign: the report is above; but not written: --out {out / 'summary.json'}: "
        "no space left on device"
    )
    assert "campaign [best]" in text and "summary:" not in text  # the report, without the file it lacks
    assert (out / "worst").is_dir() and len(list((out / "worst").glob("*.csv"))) == 2  # the rest is written
    assert any(out.glob("flights.*")) and not (out / "summary.json").exists()
    no_temporary_files(out)


def test_fleet_records_on_a_full_disk(tmp_path):
    """The fleet's own files at the end (fleet.json, --json): one lost, the other written, both said."""
    from offboard_cli.fleet import Flown, _write_json

    flown = Flown(results=[], summary={"vehicles": [], "exit_code": 0}, log_dir=tmp_path)
    with pytest.MonkeyPatch.context() as mp:
        full_disk_for(mp, tmp_path / "fleet.json")
        _write_json(flown, tmp_path / "fleet.json", str(tmp_path / "copy.json"))
    assert flown.outputs.failed == [f"--log-dir {tmp_path / 'fleet.json'}: no space left on device"]
    assert json.loads((tmp_path / "copy.json").read_text())["vehicles"] == []
    with pytest.raises(Exception, match="records incomplete: --log-dir .*fleet.json: no space left") as exc:
        flown.outputs.check("flown as planned", "records incomplete")
    assert getattr(exc.value, "code", None) == WRITE_FAILED


# ---- a real full disk: a tiny tmpfs in a user and mount namespace ------------------------------------

UNSHARE = shutil.which("unshare")


def _namespaces_work() -> bool:
    if UNSHARE is None:
        return False
    return subprocess.run([UNSHARE, "-rm", "true"], capture_output=True, timeout=10).returncode == 0


@pytest.mark.skipif(not _namespaces_work(), reason="no user namespaces here (unshare -rm)")
@pytest.mark.parametrize("command", ["compare", "analyze"])
def test_json_on_a_real_full_disk(tmp_path, command):
    """--json on a 16 KiB tmpfs filled up first (an empty file can still be made there, so the check
    up front passes, as it would on a disk that fills while the command runs): the write fails for
    real with ENOSPC, one line names it, exit 7; --record on another disk is kept."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    argv = [*COMPARE, "--record", str(tmp_path / "rec")] if command == "compare" else ["analyze", str(FIXTURE)]
    script = (
        f'mount -t tmpfs -o size=16k tmpfs "{mnt}" || exit 99; '
        f'dd if=/dev/zero of="{mnt}/fill" bs=4k count=64 2>/dev/null; "$@"'
    )
    cmd = [sys.executable, "-m", "offboard_cli", *argv, "--json", str(mnt / "out.json")]
    proc = subprocess.run(
        [UNSHARE, "-rm", "sh", "-c", script, "sh", *cmd], capture_output=True, text=True, timeout=90, cwd=ROOT
    )
    assert "Traceback" not in proc.stderr
    assert proc.returncode == WRITE_FAILED, (proc.returncode, proc.stderr[-2000:])
    last = proc.stderr.strip().splitlines()[-1]
    assert last.endswith(f"but not written: --json {mnt / 'out.json'}: no space left on device"), last
    assert ("| PD control" if command == "compare" else "vs the ground truth") in proc.stdout
    if command == "compare":
        assert len(list((tmp_path / "rec").glob("*.csv"))) == 2


def test_a_name_that_is_not_utf8_on_a_strict_stdout(tmp_path):
    """A run directory and a --json whose names are not UTF-8 (Python keeps the bytes as surrogates):
    with a strict stdout (PYTHONIOENCODING=utf-8) the report used to raise UnicodeEncodeError after
    the analysis; now the name is printed with escapes and the file is written under its own bytes."""
    run_dir = Path(os.fsdecode(bytes(tmp_path) + b"/run-\xff"))
    run_dir.mkdir()
    shutil.copy(FIXTURE / "flight.csv", run_dir / "flight.csv")
    out = Path(os.fsdecode(bytes(tmp_path) + b"/a-\xfe.json"))
    proc = subprocess.run(
        [sys.executable, "-m", "offboard_cli", "analyze", str(run_dir), "--json", str(out)],
        capture_output=True,
        timeout=60,
        cwd=ROOT,
        env=dict(os.environ, PYTHONIOENCODING="utf-8"),
    )
    assert b"Traceback" not in proc.stderr and proc.returncode == 0, proc.stderr[-2000:]
    assert b"run-\\udcff/flight.csv" in proc.stdout
    assert json.loads(out.read_text())["rows"] > 0
