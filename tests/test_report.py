"""`offboard report`: the page is built from recorded run directories, and written by a small
campaign and a two-vehicle loopback fleet at their end, and opened in a real headless Chromium
(Debian's package): it loads with no console error, every bokeh figure renders a canvas and the
expected sections are in the DOM.

Bokeh draws inside shadow roots, which --dump-dom does not serialize, so the test adds a probe to
its copy of the page: once the bokeh document is idle (every view rendered) it counts the drawn
canvases (width and height > 0) through the shadow roots and writes the count into the DOM.
"""

from __future__ import annotations

import contextlib
import json
import math
import re
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"
CHROMIUM = Path("/usr/bin/chromium")
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-logging=stderr",
    "--v=0",
    "--virtual-time-budget=10000",
]
PROBE = """<script>
(function () {
  function walk(node, out) {
    var all = node.querySelectorAll("*");
    for (var i = 0; i < all.length; i++) {
      var el = all[i];
      if (el.tagName === "CANVAS" && el.width > 0 && el.height > 0) out.canvases++;
      if (el.shadowRoot) walk(el.shadowRoot, out);
    }
    return out;
  }
  var timer = setInterval(function () {
    if (!window.Bokeh || !Bokeh.documents || !Bokeh.documents.length || !Bokeh.documents[0].is_idle) return;
    clearInterval(timer);
    var p = document.createElement("div");
    p.id = "probe";
    p.setAttribute("data-canvases", String(walk(document, {canvases: 0}).canvases));
    document.body.appendChild(p);
  }, 50);
})();
</script>"""

# first in the page: console.error's level does not show in chromium's log (every CONSOLE line says
# INFO), so its messages are marked; an uncaught exception shows as "Uncaught" by itself
MARK_ERRORS = """<script>
(function () {
  var error = console.error.bind(console);
  console.error = function () { error.apply(null, ["CONSOLE-ERROR"].concat([].slice.call(arguments))); };
})();
</script>"""

PAPER = ROOT / "configs" / "paper.toml"
FLEET = ROOT / "configs" / "fleet.toml"
RUNS = {
    "px4-sih": DATA / "px4-sih" / "runner-figure-eight",  # a real SITL flight: no summary, truth in its tlog
    "loopback": DATA / "loopback-sim" / "best-lockstep",  # every column, summary.json, events
    "campaign": DATA / "campaign" / "mass-adaptive-pd",
}


def offboard(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "offboard_cli", *args], capture_output=True, text=True, timeout=120, cwd=ROOT
    )


def figures_in(page: str) -> int:
    """The bokeh figures the page's document holds (its JSON names each model's type)."""
    return len(re.findall(r'"name":"Figure"', page))


def open_in_chromium(page: Path) -> tuple[str, str]:
    """(the DOM after the scripts ran, chromium's stderr) of the page with the probe added."""
    text = page.read_text(encoding="utf-8")
    end, head = text.rfind("</body>"), text.find("<head>") + len("<head>")
    probed = page.with_name(page.stem + "-probed.html")
    probed.write_text(text[:head] + MARK_ERRORS + text[head:end] + PROBE + text[end:], encoding="utf-8")
    with tempfile.TemporaryDirectory() as profile:
        out = subprocess.run(
            [str(CHROMIUM), *FLAGS, f"--user-data-dir={profile}", "--dump-dom", probed.as_uri()],
            capture_output=True,
            text=True,
            timeout=60,
        )
    return out.stdout, out.stderr


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    from offboard.records.report import write_report

    out = tmp_path_factory.mktemp("reports")
    with contextlib.chdir(ROOT):  # the summaries name their config relative to the repository
        pages = {name: write_report(run, out / f"{name}.html") for name, run in RUNS.items()}
    res = offboard("report", str(RUNS["px4-sih"]), "--out", str(out / "cli.html"))  # the command itself
    assert res.returncode == 0 and res.stdout.strip() == f"report: {out / 'cli.html'}", res.stderr
    return pages


def short_fleet(path: Path) -> Path:
    """configs/fleet.toml flown for 4 s, its references meeting at 3.5 s (as tests/test_fleet_cli.py)."""
    from runner_support import write_config

    from offboard.config import loading as config

    offsets = [(t - 2.5) % (4 * math.pi) for t in config.load(FLEET).tables["fleet"]["time_offsets_s"]]
    return write_config(path, FLEET, scenario={"duration_s": 4.0}, fleet={"time_offsets_s": offsets})


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> dict[str, Path]:
    """A small campaign (3 flights x 2 methods of 12 s, the mass and the telemetry latency drawn,
    the worst of each kept) and a two-vehicle loopback fleet (4 s, lockstep, free ports), run by
    the commands themselves: each writes its report.html at its end."""
    out = tmp_path_factory.mktemp("flown")
    camp, fleet = out / "campaign", out / "fleet"
    argv = {
        "campaign-run": ["campaign", str(PAPER), "-n", "3", "--method", "adaptive,pd", "--worst", "1", "--workers",
                         "1", "--engine", "reference", "--set", "scenario.duration_s=12", "--vary",
                         "plant.mass_kg=uniform:1.5:2.6", "--vary", "link.telemetry_latency_s=uniform:0.002:0.03",
                         "--no-plots", "--out", str(camp)],
        "fleet": ["sim", "--vehicles", "2", "--free-ports", "--config", str(short_fleet(out / "fleet.toml")),
                  "--log-dir", str(fleet), "--quiet"],
    }  # fmt: skip
    done = {}
    for name in ("fleet", "campaign-run"):  # one after the other: a lockstep fleet beside a campaign on
        # 2 loaded cores saw a prestream sample 0.209 s old (the limit is 0.2 s) and held
        proc = subprocess.Popen(
            [sys.executable, "-m", "offboard_cli", *argv[name]], cwd=ROOT, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            done[name] = (*proc.communicate(timeout=180), proc.returncode)
        finally:
            if proc.poll() is None:  # by its own PID (sim --vehicles stops its vehicles itself)
                proc.kill()
                proc.wait()
    dirs = {"campaign-run": camp, "fleet": fleet}
    for name, (stdout, stderr, code) in done.items():
        assert code == 0, f"{name}: {stderr[-2000:]}"
        assert stdout.strip().splitlines()[-1] == f"report: {dirs[name] / 'report.html'}", stdout[-1000:]
    return dirs


def test_legends_sit_above_the_plots_not_on_the_traces():
    """Every legend of a flight's plots and of a campaign's histograms is in the panel above the
    plot, in a row: none inside the plot area (one there covered the first second of the traces)."""
    from bokeh.models import Legend  # type: ignore[attr-defined]

    from offboard.records.report import flight_plots, read_columns
    from offboard.records.report_campaign import distributions, read_flights_table

    cols = read_columns(RUNS["loopback"] / "flight.csv")
    figs = flight_plots(cols, None) + distributions(read_flights_table(RUNS["campaign"]) or {})
    assert len(figs) >= 12
    for fig in figs:
        assert not [m for m in fig.center if isinstance(m, Legend)], fig.title.text
        above = [m for m in fig.above if isinstance(m, Legend)]
        assert len(above) == 1 and above[0].orientation == "horizontal" and above[0].click_policy == "hide"


def test_the_campaign_page_at_its_end_holds_every_section(flown):
    page = (flown["campaign-run"] / "report.html").read_text(encoding="utf-8")
    doc = json.loads((flown["campaign-run"] / "summary.json").read_text())
    for section in ("table2", "tails", "distributions", "bins", "latency", "worst"):
        assert f"<h2 id={section}>" in page and f"href='#{section}'" in page, section
    worst = [(g, w) for g in doc["groups"] for w in g["worst"]]
    assert len(worst) == 2  # the worst of each method
    for g, w in worst:
        anchor = f"worst-set{g['gain_set']}-{g['method']}-flight{w['flight']}"
        assert f"<h3 id={anchor}>" in page and f"href='#{anchor}'" in page  # linked from the table
        assert "overrides" in w and w["overrides"]["plant"]["mass_kg"] > 1.5  # what its bounds are loaded from
    assert page.count("bounds: its config as flown") == 2  # each against its bounds
    assert "margin to the bounds against plant.mass_kg" in page
    assert "margin to the bounds against link.telemetry_latency_s" in page
    assert "margin to the bounds" in page and "to wall x_lower m" in page  # the summary's tails and the table's
    assert figures_in(page) >= 2 * 4 + 2 + 4  # 4 plots a worst flight, 2 scatters, the histograms


def test_the_fleet_page_at_its_end_holds_every_vehicle(flown):
    from offboard.records.report_fleet import vehicle_config

    run = flown["fleet"]
    page = (run / "report.html").read_text(encoding="utf-8")
    for section in ("separation", "vehicles", "events", "vehicle-0", "vehicle-1"):
        assert f"<h2 id={section}>" in page and f"href='#{section}'" in page, section
    assert "d_min = 0.5 m" in page and "distance to its nearest peer" in page  # separation against the minimum
    assert "events and failsafes per vehicle" in page and "tracks (solid)" in page
    assert page.count("x against its reference") == 2 and page.count("lower bound") >= 6  # each vehicle's flight
    summary = json.loads((run / "vehicle-0" / "summary.json").read_text())
    assert summary["events"][-1]["text"] in page
    # `offboard report` later loads each vehicle's config moved by its formation offset (vehicle 0: 1 m north)
    with contextlib.chdir(ROOT):
        cfg = vehicle_config(summary, 0, None)
    assert cfg is not None and cfg.bounds.upper_m[1] == pytest.approx(2.2 + 1.0)


def test_no_report_skips_the_page_of_a_campaign_and_of_a_fleet(tmp_path, capsys):
    from offboard_cli import build_parser, main
    from offboard_cli.fleet import Flown, fleet_page

    out = tmp_path / "camp"
    argv = ["campaign", str(PAPER), "-n", "1", "--method", "pd", "--set", "scenario.duration_s=1", "--worst", "0",
            "--no-plots", "--workers", "1", "--engine", "reference", "--out", str(out)]  # fmt: skip
    assert main([*argv, "--no-report"]) == 0
    assert (out / "summary.json").is_file() and not (out / "report.html").exists()
    assert "report:" not in capsys.readouterr().out
    parser = build_parser()
    two = ["--connect", "udpin:127.0.0.1:14540", "--connect", "udpin:127.0.0.1:14541"]
    assert parser.parse_args(["fleet", *two, "--no-report"]).report_page is False
    assert parser.parse_args(["fleet", *two]).report_page is True
    assert parser.parse_args(["sim", "--vehicles", "2", "--no-report"]).report_page is False
    # the fleet's page at its end: skipped, written, and one line when it cannot be written
    run = tmp_path / "fleet"  # a fleet whose vehicles did not fly: the page is quick to make
    (run / "vehicle-0").mkdir(parents=True)
    (run / "vehicle-1").mkdir()
    fleet_json = {"command": "fleet", "vehicles": [{"vehicle": 0}, {"vehicle": 1}], "exit_code": 6}
    (run / "fleet.json").write_text(json.dumps(fleet_json))
    flown = Flown(results=[], summary=fleet_json, log_dir=run)
    fleet_page(flown, [], "fleet", enabled=False)
    assert not (run / "report.html").exists() and capsys.readouterr().out == ""
    fleet_page(flown, [], "fleet")
    assert capsys.readouterr().out.strip() == f"report: {run / 'report.html'}"
    page = (run / "report.html").read_text(encoding="utf-8")
    assert "<h2 id=vehicle-1>" in page and "no flight.csv (the vehicle did not fly)" in page
    (run / "report.html").unlink()
    (run / "report.html").mkdir()  # cannot be written there (as a full disk)
    fleet_page(flown, [], "fleet")
    res = capsys.readouterr()
    assert (
        res.out == ""
        and res.err.count("\n") == 1
        and res.err.startswith(f"offboard fleet: {run / 'report.html'} not written")
    )


def test_the_flight_page_holds_table_2_the_events_and_a_plot_per_signal(built):
    page = built["loopback"].read_text(encoding="utf-8")
    summary = json.loads((RUNS["loopback"] / "summary.json").read_text())
    rms_mm = f"{1e3 * summary['metrics']['rms_position_error_m']:.3f}"
    assert rms_mm in page  # Table 2 from summary.json
    truth_mm = f"{1e3 * summary['truth']['rms_vs_truth_m']:.3f}"  # no tlog: flight.csv's truth columns
    assert "truth: x_true, y_true, z_true in flight.csv" in page and truth_mm in page
    for title in ("x against its reference", "z against its reference", "attitude", "thrust U1", "telemetry age",
                  "true tracking error", "events and failsafes"):  # fmt: skip
        assert title in page, title
    assert "lower bound" in page  # the config loaded: the bounds are drawn
    assert summary["events"][-1]["text"] in page
    assert not re.search(r"<script[^>]*\ssrc=", page)  # BokehJS inline: the page loads nothing
    # a real SITL flight's trimmed record: no attitude columns, the truth from its second link
    sitl = built["px4-sih"].read_text(encoding="utf-8")
    assert "HIL_STATE_QUATERNION in second-link.tlog" in sitl and "attitude (ZYX" not in sitl
    assert "the ground truth from second-link.tlog" in sitl and "true tracking error" in sitl  # plotted too


def test_the_campaign_page_holds_table_2_the_bins_and_the_worst_flights(built):
    page = built["campaign"].read_text(encoding="utf-8")
    doc = json.loads((RUNS["campaign"] / "summary.json").read_text())
    for g in doc["groups"]:
        for w in g["worst"]:
            assert w["command"] in page
    assert "plant.mass_kg" in page and "Failures per bin" in page
    assert figures_in(page) >= 4  # the distributions


# the sections each page must show in the DOM chromium built (its headings' ids)
SECTIONS = {
    "campaign-run": ("table2", "tails", "distributions", "bins", "latency", "worst", "worst-set0-pd-flight"),
    "fleet": ("separation", "vehicles", "events", "vehicle-0", "vehicle-1"),
}


@pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium (apt-get install chromium)")
def test_each_report_renders_in_chromium_with_no_console_error(built, flown):
    # the recorded campaign's page is left out (its HTML is checked above): the campaign flown here
    # draws the same figures and more
    pages = {k: v for k, v in built.items() if k != "campaign"}
    pages.update({k: run / "report.html" for k, run in flown.items()})
    with ThreadPoolExecutor(3) as pool:
        opened = dict(zip(pages, pool.map(open_in_chromium, pages.values())))
    for name, (dom, log) in opened.items():
        for section in SECTIONS.get(name, ()):
            assert re.search(f'<h[23] id="{section}', dom), f"{name}: no section {section}"
        errors = [line for line in log.splitlines() if "Uncaught" in line or "CONSOLE-ERROR" in line]
        assert not errors, f"{name}: " + "\n".join(errors)
        assert "document idle" in log, f"{name}: bokeh never finished rendering\n{log[-2000:]}"
        probe = re.search(r'<div id="probe" data-canvases="(\d+)"', dom)
        assert probe, f"{name}: the probe never ran (bokeh did not load)"
        figures = figures_in(pages[name].read_text(encoding="utf-8"))
        assert figures >= 3 and int(probe.group(1)) >= figures, (name, figures, probe.group(1))


def test_a_directory_that_is_not_a_run_is_refused_in_one_line(tmp_path):
    res = offboard("report", str(tmp_path))
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "not a run directory" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "report.html").exists()
    (tmp_path / "flight.csv").write_text("a,b\n1,2\n")
    res = offboard("report", str(tmp_path))
    assert res.returncode == 2 and "not a flight record" in res.stderr and res.stderr.count("\n") == 1
    (tmp_path / "fleet.json").write_text("{")  # a fleet's summary cut short
    res = offboard("report", str(tmp_path))
    assert res.returncode == 2 and "fleet.json: not a readable summary" in res.stderr and res.stderr.count("\n") == 1


def test_a_fleet_vehicle_whose_records_do_not_read_is_said_on_the_page(tmp_path):
    from offboard.records.report import write_report

    for i in (0, 1):
        (tmp_path / f"vehicle-{i}").mkdir()
    (tmp_path / "vehicle-1" / "summary.json").write_text("[1,")
    (tmp_path / "fleet.json").write_text(json.dumps({"vehicles": [{"vehicle": 0}, {"vehicle": 1}], "exit_code": 6}))
    page = write_report(tmp_path).read_text(encoding="utf-8")
    assert "<h2 id=vehicle-0>" in page and "the vehicle did not fly" in page  # vehicle 0: no records
    assert "<h2 id=vehicle-1>" in page and "vehicle-1/summary.json: not a readable summary" in page


def test_the_page_at_the_end_of_a_flight_never_fails_it(tmp_path, capsys):
    """fly / sim write report.html into --log-dir from flight.csv and summary.json alone (no tlog
    read); one that cannot be made is one line on stderr and returns normally (the exit code stays)."""
    import shutil

    from offboard.config import loading as config
    from offboard_cli.fly import report_page

    run = tmp_path / "run"
    shutil.copytree(RUNS["loopback"], run)
    cfg = config.load(ROOT / "configs" / "paper.toml", "best")
    summary = json.loads((run / "summary.json").read_text())
    report_page(summary, run, cfg, "sim")
    out = capsys.readouterr()
    assert out.out.strip() == f"report: {run / 'report.html'}" and out.err == ""
    page = (run / "report.html").read_text(encoding="utf-8")
    assert "x_true, y_true, z_true in flight.csv" in page and "lower bound" in page
    (run / "report.html").unlink()
    (run / "report.html").mkdir()  # the page cannot be written there (as a full disk)
    report_page(summary, run, cfg, "sim")
    out = capsys.readouterr()
    assert (
        out.out == ""
        and out.err.count("\n") == 1
        and out.err.startswith(f"offboard sim: {run / 'report.html'} not written")
    )
    report_page(summary, run, cfg, "sim", enabled=False)  # --no-report
    assert capsys.readouterr().err == "" and (run / "report.html").is_dir()
