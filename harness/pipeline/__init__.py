"""Layer 7, pipeline: the runs that put the layers together: compare (plan, render, measure,
records), report (suites to an HTML page and report.json), history (SQLite), sweeps and benches.
Imports point into the layers below and this one."""
