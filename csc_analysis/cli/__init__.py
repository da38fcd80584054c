"""The ``csc`` command line: thin, it parses, calls the package and prints.

Every command is a module in :mod:`csc_analysis.cli.commands` defining ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``; it is found automatically. Options that
every command shares (``--scenario``, ``--set``, ``--json``) come from :mod:`.common`.
Bad input (any :class:`ValueError` subclass from the package) becomes a one-line message
on stderr and exit status 2, never a traceback; so does a number too large for the model's
floating point (:class:`OverflowError`) or a request too large for memory
(:class:`MemoryError`) that slipped past the checks. While a command runs, file descriptor 1
is a copy of stderr and only the command's own prints reach stdout
(:func:`csc_analysis.fdio.stdout_for_python_only`): a C library's print can never make
``--json`` output invalid.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from ..errors import CSCError
from ..fdio import stdout_for_python_only
from . import commands


def _command_modules():
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"{commands.__name__}.{info.name}")


def build_parser() -> argparse.ArgumentParser:
    from .. import __version__

    parser = argparse.ArgumentParser(
        prog="csc", description="csc_analysis: closed-loop sensing, communication and control "
        "(reproduction, audit, bounds and sensitivity of Meng et al.)")
    parser.add_argument("--version", action="version", version=f"csc_analysis {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with stdout_for_python_only():
            return int(args._run(args) or 0)
    except (ValueError, CSCError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"csc {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except (OverflowError, MemoryError) as exc:  # a value beyond what the checks foresaw
        what = "a number too large for float64" if isinstance(exc, OverflowError) else \
            "more memory than available"
        print(f"csc {args.command}: error: the input asks for {what} ({type(exc).__name__}: "
              f"{exc}); use smaller values", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"csc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
