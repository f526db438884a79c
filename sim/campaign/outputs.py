"""Everything a finished campaign writes, in one place: the table, the worst records, the plots,
the sweep's ranking, the JSON summary (with the timing, measured to the end of the report) and the
printed text."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from sim.campaign import sweep
from sim.campaign.report import sweep_labels, write_table, write_worst
from sim.campaign.run import CampaignResult
from sim.campaign.summary import plant_steps, report_text, summary_doc, write_summary


@dataclass(frozen=True)
class OutputOptions:
    table_format: str = "auto"
    plots: bool = True
    keep_worst: int = 5
    objective: str = "p95_rms"


def write_outputs(
    result: CampaignResult, out_dir: Path, compare_options: frozenset[str], opts: OutputOptions, started: float
) -> str:
    """Write the campaign's files under out_dir; returns the report to print."""
    t0 = time.perf_counter()
    out_dir.mkdir(parents=True, exist_ok=True)
    table = write_table(result, out_dir, opts.table_format)
    worst = {g.index: write_worst(result, g, out_dir, compare_options, opts.keep_worst) for g in result.groups}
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
    figures = []
    if opts.plots:
        from sim.campaign import plots

        (out_dir / "plots").mkdir(exist_ok=True)
        figures.append(plots.histograms(result, out_dir / "plots" / "metrics.png"))
        if any(worst.values()):
            figures.append(plots.worst_tracks(result, worst, out_dir / "plots" / "worst_tracks.png"))
        for g in result.groups:
            for w in worst[g.index]:
                title = f"[{result.base.preset}] {g.method.value} flight {w['flight']}: {w['category']}" + (
                    f": {w['reason'].split(' (')[0]}" if w["reason"] else ""
                )
                png = Path(w["record"]).with_suffix(".png")
                w["plot"] = str(
                    plots.flight_figure(g.worst[w["flight"]], g.flights[w["flight"]].cfg.bounds, png, title)
                )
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
    summary = write_summary(doc, out_dir)
    files = [f"table: {table}", f"summary: {summary}"] + [f"plot: {p}" for p in figures]
    return report_text(doc) + "\n" + "\n".join(files)
