"""`offboard report`: the page is built from recorded run directories and opened in a real headless
Chromium (Debian's package): it loads with no console error and every bokeh figure renders a canvas.

Bokeh draws inside shadow roots, which --dump-dom does not serialize, so the test adds a probe to
its copy of the page: once the bokeh document is idle (every view rendered) it counts the drawn
canvases (width and height > 0) through the shadow roots and writes the count into the DOM.
"""

from __future__ import annotations

import contextlib
import json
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
    from offboard.report import write_report

    out = tmp_path_factory.mktemp("reports")
    with contextlib.chdir(ROOT):  # the summaries name their config relative to the repository
        pages = {name: write_report(run, out / f"{name}.html") for name, run in RUNS.items()}
    res = offboard("report", str(RUNS["px4-sih"]), "--out", str(out / "cli.html"))  # the command itself
    assert res.returncode == 0 and res.stdout.strip() == f"report: {out / 'cli.html'}", res.stderr
    return pages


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


@pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium (apt-get install chromium)")
def test_each_report_renders_in_chromium_with_no_console_error(built):
    with ThreadPoolExecutor(len(built)) as pool:
        opened = dict(zip(built, pool.map(open_in_chromium, built.values())))
    for name, (dom, log) in opened.items():
        errors = [line for line in log.splitlines() if "Uncaught" in line or "CONSOLE-ERROR" in line]
        assert not errors, f"{name}: " + "\n".join(errors)
        assert "document idle" in log, f"{name}: bokeh never finished rendering\n{log[-2000:]}"
        probe = re.search(r'<div id="probe" data-canvases="(\d+)"', dom)
        assert probe, f"{name}: the probe never ran (bokeh did not load)"
        figures = figures_in(built[name].read_text(encoding="utf-8"))
        assert figures >= 3 and int(probe.group(1)) >= figures, (name, figures, probe.group(1))


def test_a_directory_that_is_not_a_run_is_refused_in_one_line(tmp_path):
    res = offboard("report", str(tmp_path))
    assert res.returncode == 2
    assert res.stderr.count("\n") == 1 and "not a run directory" in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "report.html").exists()
    (tmp_path / "flight.csv").write_text("a,b\n1,2\n")
    res = offboard("report", str(tmp_path))
    assert res.returncode == 2 and "not a flight record" in res.stderr and res.stderr.count("\n") == 1


def test_the_page_at_the_end_of_a_flight_never_fails_it(tmp_path, capsys):
    """fly / sim write report.html into --log-dir from flight.csv and summary.json alone (no tlog
    read); one that cannot be made is one line on stderr and returns normally (the exit code stays)."""
    import shutil

    from offboard import config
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
