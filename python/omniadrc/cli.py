"""The ``omniadrc`` command line program.

Subcommands live in :mod:`omniadrc.commands` (one module each); this module only builds the
parser and turns errors into one-line messages with a non-zero exit status:

* a bad argument, an invalid scenario or any ``ValueError``/``TypeError`` raised by the native
  core → ``omniadrc <command>: error: <message>`` on stderr, exit status 2;
* a file that cannot be read or written → the same line, exit status 1.

No traceback is ever shown for those; any other exception is a bug and propagates.

Ctrl-C, ``SIGTERM`` and ``SIGHUP`` unwind the command in order (a session stops and disarms
the board, an emulator's QEMU is stopped, see :mod:`omniadrc.link.emulator`): exit status 130
for Ctrl-C, ``128 + signum`` for the others.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from omniadrc.commands import demo, gains, reproduce, simulate, sweep, tune
from omniadrc.link.emulator import Terminated, signals_as_interrupt

#: Subcommand modules; each has ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args)``.
COMMANDS = (gains, simulate, reproduce, sweep, tune, demo)


class UsageError(Exception):
    """A user error reported as one line on stderr with exit status 2.

    ``prog`` names the (sub)command whose arguments were wrong.
    """

    def __init__(self, message: str, prog: str | None = None) -> None:
        super().__init__(message)
        self.prog = prog


class _OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage block) and exit with 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message, self.prog)


def build_parser() -> argparse.ArgumentParser:
    """The full parser: global options and one subparser per command."""
    parser = _OneLineParser(
        prog="omniadrc",
        description=(
            "ADRC with a Taylor disturbance predictor for omnidirectional robots with input "
            "delay: observer gain design, closed-loop simulation, the paper's results "
            "reproduced, and parameter sweeps."
        ),
    )
    from omniadrc import __version__

    parser.add_argument("--version", action="version", version=f"omniadrc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_OneLineParser)
    sub.required = True
    for module in COMMANDS:
        p = sub.add_parser(
            module.NAME,
            help=module.HELP,
            description=module.__doc__.strip().splitlines()[0] if module.__doc__ else None,
        )
        module.add_arguments(p)
        p.set_defaults(_run=module.run, _prog=p.prog)
    from omniadrc.link.cli import add_subcommands

    add_subcommands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    prog = "omniadrc"
    try:
        args = parser.parse_args(argv)
        prog = args._prog
        with signals_as_interrupt():
            status = args._run(args)
    except UsageError as exc:
        print(f"{exc.prog or prog}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except (ValueError, TypeError) as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    except Terminated as exc:
        print(f"{prog}: terminated by {exc}", file=sys.stderr)
        return 128 + exc.signum
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    return int(status or 0)


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
