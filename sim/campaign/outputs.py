"""Everything a finished campaign writes, in one place: the table, the worst records, the plots,
the sweep's ranking, the JSON summary (with the timing, measured to the end of the report) and the
printed text."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from offboard.command.output_paths import Outputs
from sim.campaign import sweep
from sim.campaign.report import sweep_labels, worst_stem, write_table, write_worst
from sim.campaign.run import CampaignResult
from sim.campaign.summary import plant_steps, report_text, summary_doc, write_summary


@dataclass(frozen=True)
class OutputOptions:
    table_format: str = "auto"
    plots: bool = True
    keep_worst: int = 5
    objective: str = "p95_rms"


def write_outputs(
    result: CampaignResult,
    out_dir: Path,
    compare_options: frozenset[str],
    opts: OutputOptions,
    started: float,
    outputs: Outputs | None = None,
) -> str:
    """Write the campaign's files under out_dir; returns the report to print. A file that cannot be
    written (a full disk) is kept in `outputs` (offboard.command.output_paths: the command says so and
    exits 7) and the others are still written; the report names only those written."""
    outputs = outputs or Outputs()
    t0 = time.perf_counter()
    table = outputs.attempt("--out", out_dir, lambda: write_table(result, out_dir, opts.table_format))
    worst = {g.index: write_worst(result, g, out_dir, compare_options, opts.keep_worst, outputs) for g in result.groups}
    ranking = None
    if result.sweeps:
        ranking = sweep.rank(
            [
                {"gain_set": g.gain_set.index, "method": g.method.value, "metrics": g.metrics,
                 "gains": dict(zip(sweep_labels(result), g.gain_set.values))}
                for g in result.groups
            ],
            opts.objective,
        )  # fmt: skip
    figures = _figures(result, worst, out_dir, outputs) if opts.plots else []
    end = time.perf_counter()
    fly_s = result.timing_s["fly_s"]
    timing = {
        **result.timing_s,
        "report_s": end - t0,
        "total_s": end - started,
        "plant_steps_per_s": plant_steps(result) / max(fly_s, 1e-9),
        "objective": opts.objective,
    }
    doc = summary_doc(result, worst, ranking, timing)
    summary = outputs.attempt("--out", out_dir / "summary.json", lambda: write_summary(doc, out_dir))
    files = [f"table: {table}"] if table else []
    files += [f"summary: {summary}"] if summary else []
    files += [f"plot: {p}" for p in figures]
    return report_text(doc) + "\n" + "\n".join(files)


def _figures(result: CampaignResult, worst: dict, out_dir: Path, outputs: Outputs) -> list[Path]:
    """The campaign's figures under out_dir/plots and each worst flight's beside its record."""
    from sim.campaign import plots

    figures = [
        outputs.attempt("--out", out_dir / "plots", lambda: plots.histograms(result, out_dir / "plots" / "metrics.png"))
    ]
    if any(worst.values()):
        tracks = out_dir / "plots" / "worst_tracks.png"
        figures.append(outputs.attempt("--out", tracks, lambda: plots.worst_tracks(result, worst, tracks)))
    for g in result.groups:
        for w in worst[g.index]:
            title = f"[{result.base.preset}] {g.method.value} flight {w['flight']}: {w['category']}" + (
                f": {w['reason'].split(' (')[0]}" if w["reason"] else ""
            )
            png = out_dir / "worst" / f"{worst_stem(g, w['flight'])}.png"
            bounds = g.flights[w["flight"]].cfg.bounds
            drawn = outputs.attempt("--out", png, plots.flight_figure, g.worst[w["flight"]], bounds, png, title)
            w["plot"] = str(drawn) if drawn else None
    return [f for f in figures if f is not None]
