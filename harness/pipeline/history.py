"""Report history in SQLite: one `runs` row per report run and its `records`, written in one
transaction, so an interrupted run leaves no partial run and loses nothing recorded before."""
from __future__ import annotations

import json
import sqlite3
from pathlib import Path

from harness.core import faults
from harness.core.errors import HarnessError
from harness.evaluate import metric_registry

SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
  id INTEGER PRIMARY KEY AUTOINCREMENT, date TEXT NOT NULL, suite TEXT NOT NULL,
  git_commit TEXT, versions TEXT, machine TEXT, accepted INTEGER NOT NULL DEFAULT 0);
CREATE TABLE IF NOT EXISTS records (
  run_id INTEGER NOT NULL REFERENCES runs(id), scene TEXT, material TEXT, variant TEXT,
  metric TEXT, value REAL, noise_floor REAL);
CREATE INDEX IF NOT EXISTS records_key ON records(scene, material, variant, metric);
"""
METRICS = metric_registry.tracked()      # the gated metrics (harness/evaluate/metric_registry.py)
RECORD_COLUMNS = {"run_id", "scene", "material", "variant", "metric", "value", "noise_floor"}
RUN_COLUMNS = {"id", "date", "suite", "git_commit", "versions", "machine", "accepted"}
BUSY_TIMEOUT_S = 30.0   # how long a locked database is waited for before the busy message


class HistoryError(HarnessError):
    pass


def connect(path: Path, create: bool = True) -> sqlite3.Connection:
    """Open (or, with create, make) the history database; HistoryError naming the file when it is
    a folder, not SQLite, of another schema, or cannot be written."""
    path = Path(path)
    if path.is_dir():
        raise HistoryError(f"{path}: is a directory; --history/--db needs a database file")
    if not create and not path.exists():
        raise HistoryError(f"{path}: no such history database (a report run creates it: `tsmh report`)")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        con = sqlite3.connect(path, timeout=BUSY_TIMEOUT_S)
        con.executescript(SCHEMA)
        for table, need in (("records", RECORD_COLUMNS), ("runs", RUN_COLUMNS)):
            cols = {r[1] for r in con.execute(f"PRAGMA table_info({table})")}
            if not need <= cols:
                con.close()
                raise HistoryError(f"{path}: a SQLite database of another schema (its `{table}` table lacks the "
                                   f"harness' columns {sorted(need - cols)}); it was left untouched: point "
                                   "--history/--db at a new file")
        return con
    except sqlite3.OperationalError as e:
        if "locked" in str(e) or "busy" in str(e):
            raise HistoryError(f"{path}: busy: another process has held its lock for {BUSY_TIMEOUT_S:g} s (a report "
                               "writing its run?); try again when it has finished, nothing is wrong with the file") from None
        raise HistoryError(f"{path}: not a usable history database ({e}); point --history/--db at a new file") from None
    except sqlite3.DatabaseError as e:
        raise HistoryError(f"{path}: not a usable history database ({e}); point --history/--db at a new file") from None
    except OSError as e:
        raise HistoryError(f"{path}: cannot open the history database ({e.strerror or e})") from None


def append_run(path: Path, suite: str, records: list, meta: dict, accept: bool = False) -> int:
    con = connect(path)
    try:
        with con:  # one transaction
            cur = con.execute("INSERT INTO runs(date, suite, git_commit, versions, machine, accepted) VALUES (?,?,?,?,?,?)",
                              (meta["date"], suite, meta.get("git_commit"), json.dumps(meta.get("versions", {})),
                               meta.get("machine"), int(accept)))
            run_id = cur.lastrowid
            rows = []
            for r in records:
                for m in METRICS:
                    if r.get(m) is not None:
                        rows.append((run_id, r["scene"], r["material"], r["variant"], m, r[m], r.get(f"noise_floor_{m}")))
            con.executemany("INSERT INTO records VALUES (?,?,?,?,?,?,?)", rows)
            faults.point("history-append")
        return run_id
    finally:
        con.close()


def accept(path: Path, run_id: int) -> dict:
    """Mark a past run as an accepted baseline (no re-run); HistoryError for an unknown id."""
    con = connect(path, create=False)
    try:
        row = con.execute("SELECT id, date, suite FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise HistoryError(f"{path}: no run {run_id} (`tsmh history` lists the runs)")
        with con:
            con.execute("UPDATE runs SET accepted = 1 WHERE id = ?", (run_id,))
        return {"run_id": row[0], "date": row[1], "suite": row[2]}
    finally:
        con.close()


def baseline_info(path: Path, suite: str, run_id: int | None = None) -> dict | None:
    """{"run_id", "date"} of the named run or of the suite's last accepted one; None if none."""
    con = connect(path)
    try:
        if run_id is None:
            row = con.execute("SELECT id, date FROM runs WHERE suite = ? AND accepted = 1 ORDER BY id DESC LIMIT 1",
                              (suite,)).fetchone()
        else:
            row = con.execute("SELECT id, date FROM runs WHERE id = ?", (run_id,)).fetchone()
            if row is None:
                raise HistoryError(f"{path}: --baseline {run_id}: no such run (`tsmh history` lists the runs)")
        return {"run_id": row[0], "date": row[1]} if row else None
    finally:
        con.close()


def baseline(path: Path, suite: str, before_run: int | None = None, run_id: int | None = None) -> dict:
    """{(scene, material, variant, metric): (value, floor)} of the named or last accepted run."""
    con = connect(path)
    try:
        if run_id is None:
            q = "SELECT id FROM runs WHERE suite = ? AND accepted = 1"
            args = [suite]
            if before_run is not None:
                q += " AND id < ?"
                args.append(before_run)
            row = con.execute(q + " ORDER BY id DESC LIMIT 1", args).fetchone()
            if row is None:
                return {}
            run_id = row[0]
        elif con.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone() is None:
            raise HistoryError(f"{path}: --baseline {run_id}: no such run (`tsmh history` lists the runs)")
        return {(s, ma, v, m): (val, fl) for s, ma, v, m, val, fl in con.execute(
            "SELECT scene, material, variant, metric, value, noise_floor FROM records WHERE run_id = ?", (run_id,))}
    finally:
        con.close()


def trend(path: Path, metric: str = "flip", scene: str | None = None, create: bool = True,
          suite: str | None = None, material: str | None = None, variant: str | None = None,
          with_accepted: bool = False) -> list[tuple]:
    """(run id, date, suite, scene, material, variant, value, floor[, accepted]) rows, oldest
    first, filtered."""
    con = connect(path, create=create)
    try:
        acc = ", runs.accepted" if with_accepted else ""
        q = ("SELECT runs.id, runs.date, runs.suite, scene, material, variant, value, noise_floor" + acc + " FROM records "
             "JOIN runs ON runs.id = records.run_id WHERE metric = ?")
        args = [metric]
        for col, val in (("scene", scene), ("runs.suite", suite), ("material", material), ("variant", variant)):
            if val:
                q += f" AND {col} = ?"
                args.append(val)
        return list(con.execute(q + " ORDER BY runs.id", args))
    finally:
        con.close()


HIGHER_IS_WORSE = {m: metric_registry.higher_is_worse(m) for m in METRICS}


def regressions(records: list, base: dict, tolerance: float) -> list[dict]:
    """A metric is a regression when it is worse than the baseline by more than the noise floor
    plus `tolerance` (absolute, in the metric's units)."""
    out = []
    for r in records:
        for m in METRICS:
            key = (r["scene"], r["material"], r["variant"], m)
            if key not in base or r.get(m) is None:
                continue
            old, _ = base[key]
            floor = r.get(f"noise_floor_{m}") or 0.0
            worse = (r[m] - old) if HIGHER_IS_WORSE[m] else (old - r[m])
            # the reference's own noise moves the metric by about its floor (SSIM: by 1 - floor)
            slack = metric_registry.noise_margin(m, r.get(f"noise_floor_{m}"))
            if worse > slack + tolerance:
                out.append({"scene": r["scene"], "material": r["material"], "variant": r["variant"],
                            "metric": m, "baseline": old, "now": r[m], "noise_floor": floor, "tolerance": tolerance})
    return out
