"""The ``vtgrasp`` command-line tool. Subcommands live in :mod:`runtime.commands`, one module each.

Exit codes shared by every command unless the command documents its own: 0 success, 1 unexpected failure,
2 communication/usage/config failure, 3 device fault. A reader that closes the pipe early (``vtgrasp ... | head``) ends the
command quietly with 141, as SIGPIPE ends a Unix tool.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import sys
from collections.abc import Sequence

import runtime.commands
from hal.errors import ConfigError, DeviceFaultError, VtgraspError

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_COMMS = 2
EXIT_FAULT = 3
EXIT_PIPE = 141  # 128 + SIGPIPE


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="vtgrasp", description="Tactile-visual, task-aware grasping: sim and robot.")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-v info, -vv debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(runtime.commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"runtime.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_COMMS
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # here, not at exit: a closed pipe is then caught below instead of printing a traceback
        return code
    except BrokenPipeError:
        # the reader went away (`| head`): nothing more to say to it; stdout goes to /dev/null so that the interpreter's
        # own flush at exit does not fail again
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_PIPE
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_COMMS
    except DeviceFaultError as exc:
        print(f"device fault: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except VtgraspError as exc:  # a device, the model, a dataset, a collection: the message names it and the fix
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_COMMS


if __name__ == "__main__":
    sys.exit(main())
