"""Where reference passes run: in-process, a local process pool, or a Dask cluster.

Every executor has `slots` (how many passes it can run at once) and `run(fn, tasks, on_result, log)`,
which runs `fn(task)` for every task and calls `on_result(result, stats)` in the coordinating
process as results arrive. A failed task is retried a bounded number of times and then reported
(HarnessError naming it); nothing is silently dropped. The cache is never written by workers.

Dask: `tsmh report --cluster tcp://HOST:PORT` (or TSMH_CLUSTER). Workers need this project
installed in the same versions (`pip install -e .` of the same commit, same Mitsuba and Dr.Jit):
the connection is refused when a worker's versions differ from the coordinator's.
"""
from __future__ import annotations

import os
import platform
from concurrent.futures import ProcessPoolExecutor, as_completed

from harness.core import settings
from harness.core.errors import HarnessError

MAX_RETRIES = 3
# Dask: how often the coordinator looks at the cluster while it waits, and how long a cluster with
# no worker at all is waited for before the run fails with a message (a SIGKILLed lone worker
# left the report silent and waiting for ever).
POLL_S = 2.0
NO_WORKERS_TIMEOUT_S = 60.0


def _stats(done, running, failed):
    return {"done": done, "running": running, "failed": failed}


class InlineExecutor:
    """Runs passes one after another in this process (Mitsuba itself uses every core)."""

    slots = 1

    def describe(self) -> dict:
        """What renders the passes, for plans, report.json and sidecars."""
        return {"kind": "inline", "slots": 1, "host": platform.node()}

    def run(self, fn, tasks, on_result, log=None):
        for i, t in enumerate(tasks):
            on_result(fn(t), _stats(i + 1, 0, 0))


class LocalExecutor:
    """A process pool sized to the machine. Each Mitsuba render is itself multi-threaded, so the
    default is one process per 8 cores (at least 1); more processes help only for many small
    references."""

    def __init__(self, workers: int | None = None):
        self.slots = workers or max(1, (os.cpu_count() or 1) // 8)

    def describe(self) -> dict:
        kind = "local processes" if self.slots > 1 else "inline"   # one slot runs in this process
        return {"kind": kind, "slots": self.slots, "host": platform.node()}

    def run(self, fn, tasks, on_result, log=None):
        if self.slots == 1:
            return InlineExecutor().run(fn, tasks, on_result)
        done = failed = 0
        with ProcessPoolExecutor(self.slots) as pool:
            futs = {pool.submit(fn, t): (t, 0) for t in tasks}
            while futs:
                for f in as_completed(list(futs)):
                    t, tries = futs.pop(f)
                    try:
                        r = f.result()
                    except Exception as e:
                        failed += 1
                        if tries + 1 > MAX_RETRIES:
                            raise HarnessError(f"reference pass {t.key}/{t.index} failed {tries + 1} times: {e}") from None
                        futs[pool.submit(fn, t)] = (t, tries + 1)
                        continue
                    done += 1
                    on_result(r, _stats(done, len(futs), failed))


class DaskExecutor:
    """Passes as tasks on a dask.distributed cluster; the coordinator merges and caches."""

    def __init__(self, address: str, versions=None, coordinator_versions: dict | None = None,
                 connect_timeout_s: float = 20.0):
        """`versions`: a picklable callable returning what must match between this machine and
        every worker (harness.reference.passes.worker_versions for references); None skips the
        check. `coordinator_versions`: this machine's view (default: `versions()` here).
        `connect_timeout_s`: how long to wait for the scheduler before saying it is unreachable."""
        try:
            from dask.distributed import Client
        except ImportError:  # pragma: no cover - dask is a pinned dependency
            raise HarnessError("dask.distributed is not installed: pip install -e . in this project") from None
        try:
            self.client = Client(address, timeout=f"{float(connect_timeout_s)}s")
        except Exception as e:
            raise HarnessError(f"cannot connect to the Dask scheduler at {address}: {e}") from None
        if versions is not None:
            self.check_versions(versions, coordinator_versions or versions())
        n = sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values())
        self.slots = max(1, n)

    def check_versions(self, versions, mine: dict) -> None:
        try:
            theirs = self.client.run(versions)
        except Exception as e:
            raise HarnessError(f"cannot ask the workers for their versions ({e}); is tsm-harness installed on them?") from None
        bad = {w: v for w, v in theirs.items() if v != mine}
        if bad:
            w, v = next(iter(bad.items()))
            diff = ", ".join(f"{k} {v.get(k)} (coordinator {mine[k]})" for k in mine if v.get(k) != mine[k])
            self.client.close()
            raise HarnessError(f"{len(bad)} Dask worker(s) run other versions, e.g. {w}: {diff}. Install the same "
                               "commit and pins on every worker (pip install -e . from this checkout)")

    def describe(self) -> dict:
        """The scheduler, its workers and their threads (asked now)."""
        try:
            info = self.client.scheduler_info()
            workers = {w: v.get("nthreads", 1) for w, v in info.get("workers", {}).items()}
            address = info.get("address")
        except Exception:
            workers, address = {}, None
        return {"kind": "dask", "scheduler": address, "slots": self.slots, "workers": workers}

    def workers(self) -> set:
        """The workers the scheduler knows now (asked, not the client's cached view)."""
        try:
            return set(self.client.run_on_scheduler(lambda dask_scheduler: list(dask_scheduler.workers)))
        except Exception:
            return set(self.client.scheduler_info().get("workers", {}))

    def run(self, fn, tasks, on_result, log=None):
        """Submit every pass and merge results as they arrive. A worker that dies mid-pass has its
        passes rescheduled by the scheduler (up to its allowed failures); a pass that kills
        workers repeatedly, or a cluster left with no worker for NO_WORKERS_TIMEOUT_S, is a
        HarnessError naming it, within bounded time: the passes already merged stay cached."""
        import time

        from dask.distributed import wait

        say = log or (lambda m: None)
        futs = [self.client.submit(fn, t, retries=MAX_RETRIES, pure=False, key=f"tsmh-{t.key}-{t.index}-{t.seed}")
                for t in tasks]
        pending, done, failed = set(futs), 0, 0
        known, empty_since = self.workers(), None
        while pending:
            try:
                finished, pending = wait(pending, timeout=POLL_S, return_when="FIRST_COMPLETED")
            except Exception:   # dask raises its TimeoutError when nothing finished in POLL_S
                finished = set()
            for f in finished:
                try:
                    r = f.result()
                except Exception as e:
                    failed += 1
                    kind = type(e).__name__
                    why = ("the workers running it died repeatedly (the pass may exhaust their memory)"
                           if kind == "KilledWorker" else f"{kind}: {e}")
                    raise HarnessError(f"reference pass {f.key} failed after {MAX_RETRIES} retries: {why}. "
                                       "The passes already merged are in the cache; rerun to continue") from None
                done += 1
                on_result(r, _stats(done, len(pending), failed))
            now_workers = self.workers()
            for w in sorted(known - now_workers):
                say(f"Dask worker {w} lost; the scheduler reschedules its passes")
            known = now_workers
            if now_workers:
                empty_since = None
            else:
                empty_since = empty_since or time.monotonic()
                if time.monotonic() - empty_since > NO_WORKERS_TIMEOUT_S:
                    for f in pending:
                        f.cancel()
                    raise HarnessError(f"the Dask cluster has had no worker for {NO_WORKERS_TIMEOUT_S:g} s with "
                                       f"{len(pending)} reference pass(es) left ({done} done and cached): start "
                                       "workers (`dask worker ADDRESS --nthreads 1`) and rerun, or run without "
                                       "--cluster")

    def close(self):
        self.client.close()


def from_address(address: str | None, versions=None):
    """DaskExecutor for an address (or $TSMH_CLUSTER), refusing workers whose `versions()`
    differ from this machine's; the local default otherwise."""
    address = address or settings.cluster_address()
    return DaskExecutor(address, versions) if address else LocalExecutor()
