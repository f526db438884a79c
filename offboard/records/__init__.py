"""What flights leave behind and what is read back from it.

`record`: the columnar record (one row per control period, CSV); `flight_log`: a flight's
log directory (flight.csv as it flies, summary.json, plots) and its progress display;
`fleet_record`: a fleet's combined records and figure; `metrics`: the paper's Table 2;
`plots`: the PNG figures; `autopilot_log`: the autopilots' own logs (PX4 ULog, ArduPilot
DataFlash) read into one shape; `analysis`: a flight's errors recomputed from its files
(`offboard analyze`); `report`: one self-contained report.html of a run directory.
"""
