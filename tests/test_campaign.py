"""`offboard campaign` (sim/campaign): distributions and keys, reproducibility whatever the
chunking, the vectorised metrics against offboard.records.metrics.table2, the worst flight's command
re-flying it exactly, the named errors. Flights are a few seconds long."""

import json
import shlex
import sys

import numpy as np
import pytest

from offboard.command.errors import ConfigError
from offboard.config import loading as config
from offboard.config.presets import parse_overrides
from offboard.control.outer_loop import Method
from offboard.records.metrics import table2
from offboard.records.record import COLUMNS, Record
from offboard_cli import main
from offboard_cli.campaign import compare_options
from sim.batch import fly_batch
from sim.campaign.distributions import (
    Choice,
    Constant,
    DistributionError,
    Grid,
    LogUniform,
    Normal,
    Scale,
    Uniform,
    parse_distribution,
)
from sim.campaign.keys import CampaignInputError, format_link, parse_key, parse_link, parse_vary, set_value
from sim.campaign.metrics import flight_metrics
from sim.campaign.plan import MAX_FLIGHTS, CampaignSpec, build_flights
from sim.campaign.report import read_table, table_columns
from sim.campaign.run import RunOptions, run_campaign
from sim.campaign.stats import rate_ci, tails
from sim.campaign.sweep import gain_sets, rank
from sim.campaign.tasks import worst_first
from sim.closed_loop import run
from sim.link_impairment import LinkImpairment

SHORT = {"scenario": {"duration_s": 3.0}}
VARIES = (
    "plant.mass_kg=scale:0.7:1.3",
    "plant.inertia_kg_m2[0]=scale:0.7:1.3",
    "plant.force_disturbance_phase_rad=uniform:0:6.283185307179586",
    "scenario.initial_position_m[1]=uniform:-0.5:0.5",
    "link.telemetry_latency_s=uniform:0:0.03",
)


def spec(n=4, seed=1, varies=VARIES, **kw):
    return CampaignSpec(
        "configs/paper.toml", "best", n, seed, tuple(parse_vary(v) for v in varies), SHORT, {"setpoint_loss": 0.2}, **kw
    )


def test_distributions_parse_and_draw():
    rng = np.random.default_rng(0)
    assert parse_distribution("uniform:1:2") == Uniform(1.0, 2.0)
    assert parse_distribution("normal:0:0.1") == Normal(0.0, 0.1)
    assert parse_distribution("loguniform:0.001:0.1") == LogUniform(0.001, 0.1)
    assert parse_distribution("[1, 2.5]") == Choice((1.0, 2.5))
    assert parse_distribution("0.2") == Constant(0.2)
    assert parse_distribution("scale:0.7:1.3") == Scale(Uniform(0.7, 1.3))
    assert parse_distribution("scale:normal:1:0.1") == Scale(Normal(1.0, 0.1))
    assert parse_distribution("grid:1:3:3", allow_grid=True) == Grid((1.0, 2.0, 3.0))
    draws = [parse_distribution("loguniform:0.001:0.1").draw(rng) for _ in range(2000)]
    assert min(draws) >= 0.001 and max(draws) <= 0.1
    assert np.median(draws) == pytest.approx(0.01, rel=0.15)  # log-uniform: the geometric middle
    for bad in ("uniform:2:1", "uniform:1", "normal:0:0", "loguniform:0:1", "gauss:1:2", "[]", "[1, true]", "nan"):
        with pytest.raises(DistributionError):
            parse_distribution(bad)
    with pytest.raises(DistributionError, match="sweep"):
        parse_distribution("grid:1:2:3")


def test_keys_parse_and_set():
    assert parse_key("plant.inertia_kg_m2[2]").index == 2
    assert parse_key("link.setpoint_loss").is_link
    for bad in ("plant.mass", "nosuch.key", "plant.mass_kg[0]", "plant.inertia_kg_m2[3]", "scenario.trajectory"):
        with pytest.raises(CampaignInputError):
            parse_key(bad)
    with pytest.raises(CampaignInputError, match="link field"):
        parse_key("link.seed")  # drawn per flight
    base = config.load("configs/paper.toml", "best").tables
    over, link = {}, {}
    assert set_value(over, base, link, parse_vary("plant.inertia_kg_m2[1]=scale:0.5:2"), 2.0) == 2.0
    assert over["plant"]["inertia_kg_m2"] == [0.0048, 0.016, 0.008]
    set_value(over, base, link, parse_vary("plant.force_disturbance_bias_n=scale:0:3"), 3.0)
    assert over["plant"]["force_disturbance_bias_n"] == pytest.approx([0.48] * 3)
    set_value(over, base, link, parse_vary("link.telemetry_latency_s=uniform:0:0.05"), 0.04)
    assert link == {"telemetry_latency_s": 0.04}
    imp = LinkImpairment(telemetry_latency_s=0.1 + 0.2, setpoint_loss=0.2, seed=9)
    assert LinkImpairment(**parse_link(format_link(imp))) == imp  # repr: exact round trip
    import tomllib

    from sim.campaign.replay import toml_value

    for v in (0.1 + 0.2, 1e-300, -0.0, [1.0, 2, 3.5], 'a"b\\c', True, {"x": 1.5}, np.float64(1) / 3):
        assert tomllib.loads(f"v = {toml_value(v)}")["v"] == v  # what --set reads back is what flew


def test_flight_i_is_the_same_whatever_the_campaign():
    few, more = build_flights(spec(n=3), 0, {}, {}), build_flights(spec(n=6), 0, {}, {})
    for a, b in zip(few, more):
        assert a.drawn == b.drawn and a.link == b.link and a.overrides == b.overrides
    assert len({f.drawn for f in more}) == 6
    assert build_flights(spec(n=3, seed=2), 0, {}, {})[0].drawn != few[0].drawn


def _table(result):
    cols = table_columns(result)
    return {k: [("nan" if isinstance(x, float) and x != x else x) for x in v] for k, v in cols.items()}


@pytest.fixture(scope="module")
def small():
    """4 short impaired flights in one chunk, the 4 kept as records."""
    return run_campaign(spec(n=4), RunOptions(workers=1, chunk_size=4, keep_worst=4))


def test_same_seed_same_table_whatever_the_chunking(small):
    chunked = run_campaign(spec(n=4), RunOptions(workers=1, chunk_size=1, keep_worst=2))
    assert _table(small) == _table(chunked)
    g1, g2 = small.groups[0], chunked.groups[0]  # chunks keep more candidates; the worst K agree
    for j in worst_first(g1.metrics, np.arange(4))[:2]:
        np.testing.assert_array_equal(g1.worst[int(j)], g2.worst[int(j)])
    other = run_campaign(spec(n=1, seed=5), RunOptions(workers=1))
    assert other.groups[0].flights[0].drawn != small.groups[0].flights[0].drawn


def test_plots(small, tmp_path):
    from sim.campaign import plots
    from sim.campaign.report import write_worst

    worst = {0: write_worst(small, small.groups[0], tmp_path, frozenset(), 2)}
    assert len(worst[0]) == 2 and (tmp_path / "worst").is_dir()
    g = small.groups[0]
    one = plots.flight_figure(g.worst[worst[0][0]["flight"]], g.flights[0].cfg.bounds, tmp_path / "f.png", "worst")
    for path in (
        plots.histograms(small, tmp_path / "m.png"),
        plots.worst_tracks(small, worst, tmp_path / "w.png"),
        one,
    ):
        assert path.stat().st_size > 20_000


def test_vectorised_metrics_equal_table2_flight_by_flight():
    base = config.load("configs/paper.toml", "best", {"scenario": {"duration_s": 12.0}})
    cfgs = [base, base.with_plant(mass_kg=1.0), base, base]
    imps = [  # ideal, ideal, a failsafe, a divergence
        LinkImpairment(),
        LinkImpairment(),
        LinkImpairment(telemetry_loss=1.0),
        LinkImpairment(telemetry_latency_s=0.08, setpoint_loss=0.3, seed=3),
    ]
    batch = fly_batch(cfgs, Method.ADAPTIVE, imps)
    assert batch.failsafe[2] and batch.diverged[3]
    lo = np.array([c.bounds.lower_m for c in cfgs])
    m = flight_metrics(batch, lo, np.array([c.bounds.upper_m for c in cfgs]))
    for i, cfg in enumerate(cfgs):
        rec = Record(COLUMNS)
        for row in batch.values[i, : batch.rows_flown[i]]:
            rec.append(tuple(row))
        t2 = table2(rec, cfg.bounds, diverged=bool(batch.diverged[i]))
        assert m["bound_violation"][i] == t2["bound_violation"]
        assert m["bound_violation_m"][i] == pytest.approx(t2["bound_violation_m"], rel=1e-12, abs=0)
        expect = {
            "max_abs_x_m": t2["max_abs_position_m"][0],
            "max_abs_z_m": t2["max_abs_position_m"][2],
            "sse_x_m": t2["steady_state_error_m"][0],
            "sse_y_m": t2["steady_state_error_m"][1],
            "sse_z_m": t2["steady_state_error_m"][2],
            "sse_yaw_rad": t2["steady_state_yaw_error_rad"],
            "settling_time_s": t2["settling_time_s"],
            "rms_m": t2["rms_position_error_m"],
        }
        for k, v in expect.items():
            if v is None:
                assert np.isnan(m[k][i]), (i, k)
            else:
                assert m[k][i] == pytest.approx(v, rel=1e-12, abs=0), (i, k)
        pos = batch.values[i, : batch.rows_flown[i], 1:4]
        assert m["wall_distance_y_upper_m"][i] == pytest.approx(np.nanmin(cfg.bounds.upper_m[1] - pos[:, 1]))
    assert m["wall_distance_y_upper_m"][3] < 0  # the divergence crossed the wall
    assert 40.0 < m["max_tilt_deg"][0] < 50.0  # the `best` preset's opening manoeuvre leans ~45 deg


def _campaign_cli(tmp_path, *extra):
    return main(
        [
            "campaign",
            "configs/paper.toml",
            "-n",
            "3",
            "--seed",
            "4",
            "--set",
            "scenario.duration_s=3",
            "--vary",
            "plant.mass_kg=scale:0.7:1.3",
            "--vary",
            "plant.inertia_kg_m2[0]=normal:0.0048:0.0005",
            "--workers",
            "1",
            "--worst",
            "2",
            "--out",
            str(tmp_path / "c"),
            "--no-report",  # the page: tests/test_report.py
            *extra,
        ]
    )


def test_the_worst_flights_command_re_flies_it_exactly(tmp_path, capsys):
    assert _campaign_cli(tmp_path, "--table", "csv", "--no-plots") == 0
    out = capsys.readouterr().out
    assert "bound violations" in out and "Table 2 over the envelope" in out
    doc = json.loads((tmp_path / "c" / "summary.json").read_text())
    worst = doc["groups"][0]["worst"][0]
    argv = shlex.split(worst["command"])
    assert argv[:2] == ["offboard", "compare"] and "#" not in worst["command"]
    assert main(argv[1:]) == 0
    capsys.readouterr()
    refly = argv[argv.index("--record") + 1] + "/best-adaptive.csv"
    with open(refly) as a, open(worst["record"]) as b:
        assert a.read() == b.read()  # compare's record is the campaign's, value for value
    table = read_table(tmp_path / "c" / "flights.csv")
    assert table["flight"] == ["0", "1", "2"] and "plant.mass_kg:scale" in table


def test_an_impaired_worst_flight_re_flies_exactly_from_its_printed_values(small):
    """The printed --set values and --link re-fly the flight bit for bit (in process; `offboard
    compare --link` arrives with the kernel, then the command itself carries it)."""
    g = small.groups[0]
    from sim.campaign.replay import compare_command

    j = int(worst_first(g.metrics, np.arange(4))[0])
    f = g.flights[j]
    assert not f.link.is_ideal
    argv = shlex.split(compare_command(f, "configs/paper.toml", "best", Method.ADAPTIVE, "reference", frozenset(), "d"))
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    cfg = config.load("configs/paper.toml", "best", parse_overrides(sets))
    link = LinkImpairment(**parse_link(format_link(f.link)))
    np.testing.assert_array_equal(run(cfg, Method.ADAPTIVE, impairment=link).record.array(), g.worst[j])
    if "--link" in compare_options():  # after the kernel's merge: the command as printed
        full = compare_command(f, "configs/paper.toml", "best", Method.ADAPTIVE, "reference", compare_options(), "d")
        assert "--link" in shlex.split(full)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--vary", "plant.nosuch=uniform:0:1"], "unknown key"),
        (["--vary", "plant.drag_kg_s=uniform:2:1"], "LOW < HIGH"),
        (["--vary", "plant.drag_kg_s=uniform:-1:-0.5"], "flight 0 (seed 4): "),  # out of range, named before flying
        (["--vary", "link.setpoint_loss=uniform:1.5:2"], "probability"),
        (["--vary", "plant.mass_kg=scale:0.9:1.1"], "drawn twice"),
        (["--sweep", "position.k1=[0.5, -1]"], "position.k1"),
        (["--link", "latency=0.1"], "--link"),
        (["-n", "0"], "-n 0"),
        (["-n", str(MAX_FLIGHTS + 1)], "flight count"),
        (["-n", "60000", "--sweep", "position.k2[0]=[9, 10]"], "configs to hold"),
        (["--worst", "1000"], "--worst"),
        (["--scheduler", "localhost:8786"], "tcp://"),
        (["--sweep", "position.k1[0]=[4, 5]", "--vary", "position.k1[0]=uniform:4:5"], "drawn twice"),
    ],
)
def test_bad_input_is_one_line_exit_2_before_anything_flies(tmp_path, capsys, extra, message):
    assert _campaign_cli(tmp_path, *extra) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1
    assert not (tmp_path / "c").exists()


def test_sweep_grid_ranks_with_violations_as_a_hard_constraint():
    base = config.load("configs/paper.toml", "best")
    sets = gain_sets([parse_vary("position.k1[0]=[4, 5]", True), parse_vary("pd.kd=grid:7:9:3", True)], base, 0, 0)
    assert len(sets) == 6 and sets[1].overrides["pd"]["kd"] == [8.0, 8.0, 8.0]
    ok = {"rms_m": np.array([0.02, 0.03]), "bound_violation": np.zeros(2, bool), "diverged": np.zeros(2, bool)}
    ok["failsafe"] = np.zeros(2, bool)
    better_but_violates = {**ok, "rms_m": np.array([0.001, 0.001]), "bound_violation": np.array([False, True])}
    rows = rank(
        [
            {"gain_set": 0, "method": "adaptive", "metrics": better_but_violates, "gains": {"k": 1.0}},
            {"gain_set": 1, "method": "adaptive", "metrics": ok, "gains": {"k": 2.0}},
        ],
        "p95_rms",
    )
    assert [r["gain_set"] for r in rows] == [1, 0] and rows[0]["feasible"] and not rows[1]["feasible"]


def test_a_sweep_flies_each_set_over_the_same_envelope(tmp_path, capsys):
    assert _campaign_cli(tmp_path, "--sweep", "position.k2[0]=[9, 10]", "--no-plots", "--workers", "2") == 0
    out = capsys.readouterr().out
    assert "sweep ranked by p95_rms" in out and "on 2 local processes" in out
    doc = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert [r["rank"] for r in doc["ranking"]] == [1, 2]
    table = read_table(tmp_path / "c" / "flights.parquet")
    assert table["sweep:position.k2[0]"] == [9.0] * 3 + [10.0] * 3
    assert table["plant.mass_kg:scale"][:3] == table["plant.mass_kg:scale"][3:]  # common random numbers


def test_stats():
    assert rate_ci(0, 1000)["ci95"][1] == pytest.approx(0.00383, abs=1e-5)  # Wilson at 0 events: not 0
    t = tails(np.arange(101.0), toward_smaller=True)
    assert (t["p50"], t["tail95"], t["worst"]) == (50.0, 5.0, 0.0)


def test_a_config_error_in_a_gain_set_is_named():
    with pytest.raises(ConfigError, match="gain set"):
        build_flights(spec(n=1), 0, {"position": {"k1": [0.0, 1.0, 1.0]}}, {})


def test_failures_pile_up_in_the_bins_of_the_parameter_that_causes_them(small):
    from sim.campaign.edges import by_parameter

    g = small.groups[0]
    fake = dict(g.metrics)
    latency = np.array([f.drawn[-1] for f in g.flights])  # link.telemetry_latency_s, the last --vary
    fake["bound_violation"] = latency >= np.sort(latency)[-1]  # the flight with the longest latency "fails"
    fake["diverged"] = fake["failsafe"] = np.zeros(4, bool)
    rows = by_parameter(type(g)(g.index, g.gain_set, g.method, g.flights, fake), [v.split("=")[0] for v in VARIES])
    lat = next(r for r in rows if r["parameter"] == "link.telemetry_latency_s")
    assert sum(lat["failed"]) == 1 and lat["failed"][-1] == 1 and sum(lat["flights"]) == 4


def test_without_pyarrow_the_table_is_csv_with_exact_floats(small, tmp_path, monkeypatch):
    from sim.campaign.report import write_table

    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow now raises ImportError
    path = write_table(small, tmp_path, "auto")
    assert path.name == "flights.csv"
    table = read_table(path)
    max_x = [float(v) for v in table["max_abs_x_m"]]
    assert max_x == [float(v) for v in small.groups[0].metrics["max_abs_x_m"]]  # repr: the same doubles


def test_metrics_against_moving_walls():
    """A config with a moving corridor (issue 11's `corridor.walls_at(t_s)`) is measured against its
    walls at each row's time: here walls that close onto the reference's x at t >= 1 s."""
    from types import SimpleNamespace

    from sim.campaign.metrics import walls_of

    cfg = config.load("configs/paper.toml", "best", {"scenario": {"duration_s": 2.0}})
    batch = fly_batch([cfg], Method.ADAPTIVE)
    fixed = walls_of([cfg], batch.column("t"))
    assert fixed[0].shape == (1, 3) and not flight_metrics(batch, *fixed)["bound_violation"][0]

    def walls_at(t_s):
        x_d = cfg.reference.sample(t_s).pos_enu_m[0]
        lo, hi = (
            ((x_d - 1e-4, -2.2, -2.2), (x_d + 1e-4, 2.2, 2.2))
            if t_s >= 1.0
            else (cfg.bounds.lower_m, cfg.bounds.upper_m)
        )
        return SimpleNamespace(lower_m=lo, upper_m=hi)

    moving = SimpleNamespace(bounds=cfg.bounds, corridor=SimpleNamespace(walls_at=walls_at))
    lo, hi = walls_of([moving], batch.column("t"))
    assert lo.shape == (1, batch.values.shape[1], 3)
    m = flight_metrics(batch, lo, hi)
    assert m["bound_violation"][0] and m["wall_distance_x_lower_m"][0] < 0 < m["wall_distance_y_lower_m"][0]


def _summary_and_files(result, out):
    """summary.json without its timing, and every CSV written (the table, the worst flights' records)."""
    from sim.campaign.outputs import OutputOptions, write_outputs

    write_outputs(result, out, compare_options(), OutputOptions("csv", False, 3), 0.0)
    doc = json.loads((out / "summary.json").read_text().replace(str(out), "OUT"))  # the records' paths
    doc.pop("timing")
    return doc, {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*.csv"))}


def test_a_campaign_streamed_in_small_batches_reports_what_one_batch_does(tmp_path):
    """Issue 19: a chunk flies a batch at a time and keeps only its worst flights' records; chunks
    of 7 flown 3 at a time give the summary, table and worst records of one chunk of 1,000."""
    s = spec(n=16, varies=(*VARIES, "plant.force_disturbance_bias_n=scale:0:40"))  # some flights violate
    small_batches = run_campaign(s, RunOptions(workers=1, chunk_size=7, keep_worst=3, batch=3))
    one_batch = run_campaign(s, RunOptions(workers=1, chunk_size=1000, keep_worst=3, batch=1000))
    a, b = small_batches.groups[0], one_batch.groups[0]
    assert len(a.worst) == 3 + 3 + 2 and len(b.worst) == 3  # chunks of 7, 7, 2 flights each keep their worst
    order = worst_first(b.metrics, np.arange(16))[:3]
    assert sorted(b.worst) == sorted(int(j) for j in order)
    for j in order:
        np.testing.assert_array_equal(a.worst[int(j)], b.worst[int(j)])
    doc_a, files_a = _summary_and_files(small_batches, tmp_path / "a")
    doc_b, files_b = _summary_and_files(one_batch, tmp_path / "b")
    assert doc_a == doc_b
    assert files_a == files_b and any(name.startswith("worst") for name in files_a)
