"""Process supervision for external renderers: while a command runs this process is a child
subreaper, and when it exits (or times out) every process it left running is killed and
collected, whether it stayed in the command's process group, left it with setsid but carries
the command's TSMH_RENDER_TOKEN environment variable, or did both (an orphan this process
adopted). Also why a command could not start, in words with the fix."""
from __future__ import annotations

import contextlib
import functools
import os
import signal
import sys
import time
from pathlib import Path


# Set in every external renderer's environment; descendants inherit it, even those that leave the
# process group with setsid, so that `reap` finds every process the command started.
TOKEN_VAR = "TSMH_RENDER_TOKEN"

_PR_SET_CHILD_SUBREAPER = 36   # linux/prctl.h

_running: set[int] = set()      # the commands this process started and has not yet waited for


@contextlib.contextmanager
def adopting_orphans():
    """While a command runs, make this process a child subreaper (Linux prctl): a descendant
    orphaned by the command's exit, even one in a new session with an empty environment, becomes
    this process's child instead of init's, so `reap` finds it. A no-op where prctl is missing."""
    libc = _libc()
    on = bool(libc) and libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) == 0
    try:
        yield
    finally:
        if on:
            libc.prctl(_PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


@functools.lru_cache(maxsize=1)
def _libc():
    import ctypes
    import ctypes.util

    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


def _left_behind(pgid: int | None, token: str) -> set[int]:
    """The processes a command left (Linux /proc): those whose environment carries its token
    (descendants that left its group with setsid included), those in its process group (those
    that cleared their environment), and the children of this process in another session than
    its own (orphans it adopted as subreaper: those that did both; its own workers share its
    session, and the commands it is running are in `_running`)."""
    me, my_sid = os.getpid(), os.getsid(0)
    needle = f"{TOKEN_VAR}={token}".encode()
    out = set()
    for d in Path("/proc").iterdir() if Path("/proc").is_dir() else []:
        if not d.name.isdigit() or int(d.name) == me:
            continue
        pid = int(d.name)
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            ppid, pgrp, sid = int(fields[1]), int(fields[2]), int(fields[3])
            if (pgid is not None and pgrp == pgid) or (ppid == me and sid != my_sid and pid not in _running):
                out.add(pid)
            elif needle in (d / "environ").read_bytes().split(b"\0"):
                out.add(pid)
        except (OSError, IndexError, ValueError):
            continue
    return out


def reap(pgid: int | None, token: str) -> int:
    """Kill what a finished (or timed-out) command left behind (`_left_behind`), round after
    round until none is left (killing one orphans its children, which this process adopts), and
    collect the adopted ones (no zombie). Where /proc is missing, the process group is killed.
    The number of processes found."""
    found: set[int] = set()
    if not Path("/proc").is_dir():
        try:
            os.killpg(pgid, signal.SIGKILL)
            return 1
        except (OSError, TypeError):
            return 0
    for _ in range(16):
        pids = _left_behind(pgid, token)
        dead = _gone_or_zombie(pids)
        for pid in dead:   # an adopted zombie is this process's to collect
            _collect(pid, os.WNOHANG)
        live = pids - dead
        if not live:
            break
        for pid in live:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
        for pid in live:   # adopted orphans are this process's children now: collect them
            _collect(pid, 0)
        found |= live
        time.sleep(0.02)
    return len(found)


def _collect(pid: int, flags: int) -> None:
    try:
        os.waitpid(pid, flags)
    except ChildProcessError:   # not this process's child: its own parent collects it
        pass


def _gone_or_zombie(pids: set[int]) -> set[int]:
    """Those of `pids` that are gone or zombies (a zombie of another parent goes when that
    parent does)."""
    out = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):
            out.add(pid)
            continue
        if state in ("Z", "X"):
            out.add(pid)
    return out


def _start_failure(argv: list[str], cwd: str, e: OSError) -> str:
    """Why the command could not start, and the fix."""
    import errno

    prog = argv[0]
    here = Path(prog) if os.path.isabs(prog) else Path(cwd) / prog
    hint = f"start it through an interpreter: {{python}} {prog} ... ({{python}} is this harness's Python)"
    if here.is_file():
        if "/" not in prog and e.errno == errno.ENOENT:
            return (f"cannot start {prog!r}: a command without a '/' is looked up on PATH, and the file {here} in "
                    f"the working folder is not on it; write ./{prog} (if it is executable) or {hint}")
        if e.errno == errno.EACCES:
            return f"cannot start {prog!r}: the file {here} is not executable (chmod +x it) or {hint}"
        if e.errno == errno.ENOEXEC:
            return f"cannot start {prog!r}: the file {here} is not a program (no #! line); {hint}"
        if e.errno == errno.ENOENT:
            return f"cannot start {prog!r}: the interpreter on its #! line was not found; {hint}"
    return f"cannot start {prog!r} ({e.strerror or e}; working folder {cwd})"
