"""The ``patrol`` command: the edge where files, terminals and exit codes live.

Subcommand names are **fixed** (DESIGN.md §5). ``--json`` prints one JSON document on stdout;
human summaries and progress go to stderr. Bad input exits 2, an unanswerable request or a
link that cannot be made exits 1, each with a message naming the file, key or id. One module
per group of commands (``search``, ``planning``, ``fleet``, ``records``, ``results``, ``sites``), each command's parser
beside its handler; every handler parses, calls library functions and prints. Imports are
deferred per command, so ``patrol --help`` loads no planner.
"""

from __future__ import annotations

import argparse
import sys

from mission.cli import console, fleet, link, planning, records, results, search, sites
from mission.cli.common import EXIT_CONFIG, EXIT_PLANNING, _say, _version
from mission.errors import (
    ConfigError,
    PlanningError,
    RequestError,
    StateError,
    UsageError,
)
from transport.errors import TransportError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="patrol", description="Fleet mission planner for substation inspection robots.")
    parser.add_argument("--version", action="version", version=f"patrol {_version()}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for group in (search, planning, fleet, link, records, results, sites, console):
        group.add(sub)
    return parser


def main(argv=None) -> int:
    import signal

    # run as the program: a SIGTERM before a long-running command has set up its own handling
    # still ends it quietly
    if argv is None and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, signal.default_int_handler)
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        _say(f"patrol {args.command}: stopped")
        return 130
    except (ConfigError, UsageError, StateError, RequestError) as exc:  # bad input: a file, a flag, the state
        _say(f"patrol {args.command}: error: {exc}")
        return EXIT_CONFIG
    except PlanningError as exc:
        _say(f"patrol {args.command}: error: {exc}")
        return EXIT_PLANNING
    except TransportError as exc:  # a link that cannot be made, a message that is not what it must be
        _say(f"patrol {args.command}: error: {exc}")
        return EXIT_PLANNING
    finally:
        if argv is None:  # run as the program, and all it opened closed: the process ends
            _leave_to_the_system()


def _leave_to_the_system() -> None:
    """Keep the interpreter's exit from walking every object left: its last garbage collections
    go over all the planner, numba, pydantic and Zenoh made (some 200 000 objects), 0.3-1 s of
    a stop on a loaded two-core machine, to free what the process's end frees anyway. Python
    promises no finaliser at exit, and the commands close what they opened (sessions, records,
    the state) themselves; the frozen objects are only never collected."""
    import gc

    gc.freeze()


if __name__ == "__main__":
    sys.exit(main())

