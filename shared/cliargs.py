"""Flags every MSTT program spells the same way (argparse only: no torch, no zenoh).

- :class:`HelpFormatter`: keeps the description's layout and appends ``(default: X)`` to a flag's
  help unless the help already names its default (flags that default to nothing or off show none).
- :func:`add_log_level`: ``--log-level`` with choices (any case accepted).
- :func:`add_threads`: ``--threads N`` (``--torch-threads`` stays as a hidden alias of it).
- :func:`print_config`: the ``--print-config`` output, one JSON document on stdout.
"""
from __future__ import annotations

import argparse
import json
import sys
from typing import Any, Optional

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Raw description, and every flag's default shown once in its help."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or "%(default)" in text or action.help == argparse.SUPPRESS:
            return text
        d = action.default
        if d is None or d is False or d is argparse.SUPPRESS or d == [] or not action.option_strings:
            return text
        return f"{text} (default: %(default)s)" if text else "(default: %(default)s)"


def log_level(text: str) -> str:
    v = str(text).upper()
    if v not in LOG_LEVELS:
        raise argparse.ArgumentTypeError(f"invalid choice: {text!r} (choose from {', '.join(LOG_LEVELS)})")
    return v


def add_log_level(parser, default: str = "INFO") -> None:
    parser.add_argument("--log-level", type=log_level, default=default, metavar="{" + ",".join(LOG_LEVELS) + "}",
                        help="logging threshold (any case)")


def add_threads(parser, default: Optional[int] = 1, help: Optional[str] = None) -> None:
    """``--threads N`` (torch intra-op threads); ``--torch-threads`` is kept as a hidden alias."""
    parser.add_argument("--threads", type=int, default=default, metavar="N",
                        help=help or "torch.set_num_threads for the planners loaded here")
    parser.add_argument("--torch-threads", type=int, dest="threads", default=argparse.SUPPRESS, help=argparse.SUPPRESS)


def print_config(config: Any, file=None) -> int:
    """Write ``config`` as indented JSON (sorted keys) and return exit status 0."""
    json.dump(config, file or sys.stdout, indent=2, sort_keys=True, default=str)
    (file or sys.stdout).write("\n")
    return 0
