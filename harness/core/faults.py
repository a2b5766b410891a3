"""Fault injection for the crash tests: `TSMH_FAULT=<point>` makes the process kill itself with
SIGKILL at that point, as a power cut or `kill -9` would. Points: `history-append` (inside the
history transaction, rows inserted, not committed), `report-json` (report.json's temporary file
written, not yet renamed into place), `cache-json-copy` (a reference cache entry written, its
readable metadata copy not yet). Unset (always, outside tests) it does nothing."""
from __future__ import annotations

import os
import signal

from harness.core import settings


def point(name: str) -> None:
    if settings.fault_point() == name:
        os.kill(os.getpid(), signal.SIGKILL)
