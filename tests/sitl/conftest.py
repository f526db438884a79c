"""Fixtures of the real-SITL tier (`pytest -m sitl`; docs/tutorials/sitl.md, "The real-SITL tier").

`sitl.start(kind)` starts a fresh PX4 / ArduCopter SITL for this test (skipped, with how to build,
when OFFBOARD_SITL_DIR does not hold that build); every instance, runner and second link the test
made is stopped / closed at teardown, also when the test fails, and then the tails of their logs
are printed.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import pytest

from sitl import autopilots
from sitl.autopilots import Autopilot
from sitl.flights import Run, start_cli
from sitl.peer import SecondLink


class Sitl:
    def __init__(self, tmp_path: Path):
        self.tmp = tmp_path
        self.autopilots: list[Autopilot] = []
        self.runs: list[Run] = []
        self.links: list[SecondLink] = []
        self.closers: list = []

    def start(
        self, kind: str, wait: bool = True, env: dict[str, str] | None = None, home_east_m: float = 0.0
    ) -> Autopilot:
        why = autopilots.missing(kind)
        if why:
            pytest.skip(why)
        ap = autopilots.start(kind, self.tmp, wait=wait, env=env, home_east_m=home_east_m)
        self.autopilots.append(ap)
        autopilots.say(f"started {ap.describe()}")
        return ap

    def run(self, args: list[str], name: str = "flight", timeout_s: float = 170.0, quiet: bool = True) -> Run:
        run = start_cli(args, self.tmp / name, timeout_s, quiet=quiet)
        self.runs.append(run)
        return run

    def link(self, ap: Autopilot, url: str | None = None, signing_key: bytes | None = None, **kw) -> SecondLink:
        link = SecondLink(ap.kind, url or ap.second, ap.sysid, signing_key=signing_key, **kw)
        self.links.append(link)
        return link.open()

    def on_teardown(self, closer) -> None:
        self.closers.append(closer)

    def teardown(self, failed: bool) -> None:
        for run in self.runs:
            if run.poll() is None:
                run.kill()
                with contextlib.suppress(Exception):
                    run.proc.wait(5)
        for closer in self.closers:
            with contextlib.suppress(Exception):
                closer()
        for link in self.links:
            link.close()
        for ap in self.autopilots:
            code = ap.stop()
            autopilots.say(f"stopped {ap.describe()}: exit {code}")
        if failed:
            for run in self.runs:
                print(f"\n---- offboard {' '.join(run.argv[1:3])}: exit {run.rc}; stderr tail ----\n{run.tail(40)}")
            for ap in self.autopilots:
                print(f"\n---- {ap.describe()}: log tail ----\n{ap.log_tail(40)}")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    setattr(item, f"rep_{rep.when}", rep)


@pytest.fixture
def sitl(request, tmp_path):
    s = Sitl(tmp_path)
    yield s
    rep = getattr(request.node, "rep_call", None)
    s.teardown(failed=rep is None or rep.failed)
