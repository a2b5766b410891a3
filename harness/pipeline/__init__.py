"""Layer 7, pipeline: the runs that put the layers together: compare (the order of a comparison's
steps), the methods' side of a plan (method_costs), report (suites to an HTML page and
report.json), pages, history (SQLite), diffs between runs, sweeps, suites and benches. Imports
point into the layers below and this one."""
