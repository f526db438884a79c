"""`offboard campaign`: many randomized in-process flights of one config, on the local cores or a
Dask cluster, and what they show (counts, percentiles, Table 2 with confidence intervals, the
worst flights as records that `offboard compare` re-flies exactly).

A file per concept: distributions.py (what a --vary draws), keys.py (which config or link value it
sets), plan.py (the flights: seeds, configs, impairments), metrics.py (Table 2's metrics over a
BatchRecord, vectorised), tasks.py (one chunk of flights, the unit of work), executor.py (local
processes or Dask), stats.py (percentiles, confidence intervals), report.py (table, JSON, text),
sweep.py (gain sets ranked), replay.py (the compare command of one flight), plots.py.
"""
