"""`tsmh`: the command group and how it reports errors. A thin layer: each command parses, calls
one library function, prints. Errors the user can fix print as `FILE: key: message` and exit 2,
never a traceback; an interrupt says what was kept."""
from __future__ import annotations

import sys

import click

from harness.core.errors import HarnessError, os_error_message


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except HarnessError as e:
            click.echo(str(e), err=True)
            sys.exit(e.exit_code)
        except OSError as e:   # a file the library did not foresee (full disk, permissions): named, no traceback
            click.echo(os_error_message(e.filename or "(a file)", e), err=True)
            sys.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted: every finished reference pass is kept in the cache; the history "
                       "database has no partial run. Run the same command again to continue.", err=True)
            sys.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="tsm-harness")
def main():
    """Ground-truth validation of Translucent Shadow Maps (TSM) against Mitsuba 3 path tracing.

    Renders one scene spec with the TSM (tsm_gl), the exact dipole integral and a volumetric
    path tracer, and measures the difference (SSIM, FLIP, error maps, concavity flags).
    """
