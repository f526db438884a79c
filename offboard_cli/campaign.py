"""`offboard campaign`: N randomized in-process flights of a config (sim.campaign), on the local
cores or a Dask cluster, reported as counts, tails, Table 2 with confidence intervals and the
worst flights with the `offboard compare` commands that re-fly them."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from offboard.command.errors import UserError
from offboard.command.options import add_ranged
from offboard.command.output_paths import Outputs, check_output_dir
from offboard.command.progress import Progress
from offboard_cli import compare
from offboard_cli.report import add_no_report, page_at_end
from sim.campaign.limits import MAX_GAIN_SETS, MAX_TOTAL_FLIGHTS, MAX_WORST, OBJECTIVE_TEXT, default_workers
from sim.engines import ENGINES

if TYPE_CHECKING:  # the campaign machinery (numpy, numba) loads when a campaign runs, not for --help
    from sim.campaign.plan import CampaignSpec
    from sim.campaign.run import RunOptions

DEFAULT_ENGINE = "auto" if "auto" in ENGINES else "reference"
MAX_SEED = 2**63 - 1


WORKERS_PER_CORE = 4  # beyond the cores a worker only adds memory (each imports numpy and numba) and waits


def max_workers() -> int:
    """The most local worker processes --workers takes: WORKERS_PER_CORE per usable core."""
    return WORKERS_PER_CORE * default_workers()


def register(sub) -> None:
    p = sub.add_parser(
        "campaign",
        help="fly N randomized in-process flights and report the envelope",
        description="Fly N flights of the config's scenario in-process, each with the --vary values "
        "drawn from its own seed, and report bound violations, divergences and failsafes, the tails "
        "of Table 2's metrics, Table 2 with confidence intervals, and the worst flights with the "
        "`offboard compare` command that re-flies each. DIST: uniform:a:b, normal:mu:sigma, "
        "loguniform:a:b, [v1, v2, ...], a number, scale:a:b or scale:DIST (a factor of the config's "
        "value); --sweep also takes grid:a:b:n.",
    )
    p.add_argument("config", metavar="CONFIG", help="TOML file, e.g. configs/paper.toml")
    p.add_argument("--preset", metavar="NAME", help="preset of the file (default: its default_preset)")
    p.add_argument("-n", "--flights", type=int, required=True, metavar="N", help="flights per gain set and method")
    p.add_argument("--seed", type=int, default=0, help="the campaign's seed (flight i: SeedSequence(seed, (0, i)))")
    p.add_argument("--vary", action="append", default=[], metavar="KEY=DIST", help="SECTION.KEY[i] or link.FIELD")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE", help="a fixed override (TOML)")
    p.add_argument("--link", default="", metavar="FIELD=VALUE,...", help="fixed link impairment fields")
    p.add_argument("--method", default="adaptive", help="comma-separated subset of adaptive,non_adaptive,pd")
    p.add_argument("--engine", choices=ENGINES, default=DEFAULT_ENGINE, help=f"default {DEFAULT_ENGINE}")
    add_ranged(
        p,
        "--workers",
        lo=1,
        hi=max_workers(),
        type=int,
        default=default_workers(),
        help=f"local processes (1: in this one; default: one per usable core; at most {WORKERS_PER_CORE} per "
        "core: each is a process flying flat out)",
    )
    p.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="run on this Dask scheduler's cluster instead")
    add_ranged(
        p,
        "--chunk",
        lo=1,
        hi=MAX_TOTAL_FLIGHTS,
        type=int,
        metavar="FLIGHTS",
        help="flights per task (default: 4 tasks per worker)",
    )
    p.add_argument("--worst", type=int, default=5, metavar="K", help="keep the K worst flights' records")
    p.add_argument("--sweep", action="append", default=[], metavar="KEY=GRID", help="gain sets: lists, grid:a:b:n")
    add_ranged(
        p, "--sweep-n", lo=1, hi=MAX_GAIN_SETS, type=int, default=8, metavar="M", help="random sweep: gain sets drawn"
    )
    p.add_argument("--objective", choices=tuple(OBJECTIVE_TEXT), default="p95_rms", help="the sweep's ranking")
    p.add_argument("--out", metavar="DIR", default="runs/campaign", help="where the table, summary, plots go")
    p.add_argument("--table", choices=("auto", "parquet", "csv"), default="auto", help="auto: Parquet if pyarrow")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    add_no_report(p, "--out")
    p.epilog = (
        "exit codes: 0 done, 1 the Dask cluster failed, 2 usage/config/output path, 7 flown but an output "
        "could not be written (a full disk: each named on stderr; the report is still printed)"
    )
    p.set_defaults(func=run_campaign_command)


def compare_options() -> frozenset[str]:
    """The options `offboard compare` takes (a worst flight's command uses only those)."""
    parser = argparse.ArgumentParser()
    compare.register(parser.add_subparsers())
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return frozenset(s for a in sub.choices["compare"]._actions for s in a.option_strings)


def _is_scheduler_address(text: str) -> bool:
    """A Dask scheduler's address: SCHEME://HOST[:PORT] (blank is no address: not "run locally")."""
    scheme, sep, rest = text.strip().partition("://")
    return bool(sep) and scheme in ("tcp", "tls", "inproc", "ws", "wss") and bool(rest.strip())


def spec_from_args(args: argparse.Namespace) -> tuple[CampaignSpec, RunOptions]:
    from offboard.config.presets import parse_overrides
    from sim.campaign.keys import CampaignInputError, parse_link, parse_vary
    from sim.campaign.plan import CampaignSpec
    from sim.campaign.run import RunOptions

    try:
        varies = tuple(parse_vary(v) for v in args.vary)
        sweeps = tuple(parse_vary(v, allow_grid=True) for v in args.sweep)
        link = parse_link(args.link)
    except CampaignInputError as exc:
        raise UserError(str(exc)) from None
    if not 0 <= args.worst <= MAX_WORST:
        raise UserError(f"--worst {args.worst}: must be 0 to {MAX_WORST}")
    if args.scheduler is not None and not _is_scheduler_address(args.scheduler):
        raise UserError(f"--scheduler {args.scheduler!r}: expected an address like tcp://HOST:PORT")
    spec = CampaignSpec(
        args.config,
        args.preset,
        args.flights,
        args.seed,
        varies,
        parse_overrides(args.set),
        link,
        tuple(compare._methods(args.method)),
        args.engine,
    )
    scheduler = None if args.scheduler is None else args.scheduler.strip()
    opts = RunOptions(args.workers, scheduler, args.chunk, args.worst, sweeps, args.sweep_n)
    return spec, opts


def check_seed_and_out(args: argparse.Namespace) -> None:
    """--seed within what numpy's SeedSequence and the table take, --out a directory where files
    can be written (offboard.command.output_paths): refused (exit 2) before anything flies."""
    if not 0 <= args.seed <= MAX_SEED:  # SeedSequence takes no negative; the table stores an int64
        raise UserError(f"--seed {args.seed}: must be 0 to 2**63 - 1")
    check_output_dir(args.out, "--out")


def run_campaign_command(args: argparse.Namespace) -> int:
    from sim.campaign.executor import ClusterError
    from sim.campaign.keys import CampaignInputError
    from sim.campaign.outputs import OutputOptions, write_outputs
    from sim.campaign.run import run_campaign

    t0 = time.perf_counter()
    check_seed_and_out(args)
    spec, opts = spec_from_args(args)
    label = f"campaign {spec.n} flights"
    with Progress(label) as bar:
        try:
            result = run_campaign(spec, opts, progress=lambda k, n: bar.update(k / n))
        except CampaignInputError as exc:
            raise UserError(str(exc)) from None
        except ClusterError as exc:
            raise UserError(str(exc), code=1) from None
        bar.done(f"{result.timing_s['fly_s']:.1f} s on {result.ran_on}")
    out = OutputOptions(args.table, not args.no_plots, args.worst, args.objective)
    outputs = Outputs()
    text = write_outputs(result, Path(args.out), compare_options(), out, t0, outputs)
    print(text)
    if outputs.failed and args.report_page:  # a summary.json there now may be an older campaign's
        print(
            f"offboard campaign: {Path(args.out) / 'report.html'} not written: the records are incomplete",
            file=sys.stderr,
        )
    else:
        page_at_end(Path(args.out), "campaign", worst_configs(result), args.report_page)
    outputs.check("the report is above")
    return 0


def worst_configs(result) -> dict:
    """{worst record's name: Config} of the flights whose records were kept (the page's bounds as flown)."""
    from sim.campaign.report import worst_stem

    return {worst_stem(g, j): g.flights[j].cfg for g in result.groups for j in g.worst}
