"""The `det` command: a thin click layer that parses options and calls the library.

Library errors (DetError) become one line on stderr and exit status 1, never a traceback.
Heavy imports (cv2, torch) happen inside the commands, so `det --help` stays fast.
"""

from __future__ import annotations

import sys

import click

from dettools import __version__
from dettools.errors import DetError


class _Group(click.Group):
    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except DetError as e:
            click.echo(f"error: {e}", err=True)
            sys.exit(1)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"], "show_default": True})
@click.version_option(__version__, prog_name="det")
def main():
    """dettools: record, corrupt, detect, track, repair, replay and report on MCAP logs of
    vision-based telemanipulation (after the DET paper)."""
