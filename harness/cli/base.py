"""`tsmh`: the command group and how it reports errors. A thin layer: each command parses, calls
one library function, prints. Errors the user can fix print as `FILE: key: message` and exit 2,
never a traceback; an interrupt says what was kept."""
from __future__ import annotations

import signal
import sys

import click

from harness.core.errors import HarnessError, os_error_message


class Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the program is, so that it unwinds like an interrupt
    (external renderers' process trees killed, temporary folders removed, finished work kept)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _terminate(signum, frame):
    raise Terminated(signum)


def handle_termination() -> dict:
    """SIGTERM and SIGHUP behave like SIGINT (a no-op outside the main thread). Returns the
    handlers they replace, for `restore`."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, _terminate) for sig in (signal.SIGTERM, signal.SIGHUP)}


def restore(before: dict) -> None:
    for sig, handler in before.items():
        signal.signal(sig, handler)


class _Group(click.Group):
    def invoke(self, ctx):
        before = handle_termination()
        try:
            return super().invoke(ctx)
        except HarnessError as e:
            click.echo(str(e), err=True)
            sys.exit(e.exit_code)
        except OSError as e:   # a file the library did not foresee (full disk, permissions): named, no traceback
            click.echo(os_error_message(e.filename or "(a file)", e), err=True)
            sys.exit(2)
        except KeyboardInterrupt as e:
            what = f"terminated ({e.args[0]})" if isinstance(e, Terminated) else "interrupted"
            click.echo(f"{what}: every finished reference pass is kept in the cache; the history "
                       "database has no partial run. Run the same command again to continue.", err=True)
            sys.exit(128 + e.signum if isinstance(e, Terminated) else 130)
        finally:
            restore(before)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="tsm-harness")
def main():
    """Ground-truth validation of Translucent Shadow Maps (TSM) against Mitsuba 3 path tracing.

    Renders one scene spec with the TSM (tsm_gl), the exact dipole integral and a volumetric
    path tracer, and measures the difference (SSIM, FLIP, error maps, concavity flags).
    """
