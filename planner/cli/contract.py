"""The CLI's contract: exit statuses, one error line, and a parser that names the valid options.

Exit status of every command:

* 0: success;
* 1: the requested computation ran and failed (IK infeasible, no valid frame read);
* 2: usage error or invalid setting (bad option, impossible physical value,
  missing file, port that cannot be opened): one line on stderr, no traceback.

``--debug`` shows the traceback of any error instead.

Options are spelled as the library names what they set (``--n-links`` is
``nlink_arm(n_links=...)``, ``--create-below`` is
``SensingPipeline.create_below``); an option renamed to match the library is
refused with argparse's usage line (which lists the valid options) and a hint
naming its new spelling, and ``--help`` lists the renames.
"""

from __future__ import annotations

import argparse
import re
import sys
import traceback
from collections.abc import Callable, Mapping

#: exit statuses of the contract above
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
PROG = "planner"


class CliParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` without abbreviations (``--release`` is not ``--release-above``) whose
    commands refuse unknown options themselves (their usage line, not the top level's, lists the valid
    options) and name the new spelling of a renamed option (:func:`renamed`)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)
        self.renamed: dict[str, str] = {}

    def parse_known_args(self, args=None, namespace=None):
        ns, extras = super().parse_known_args(args, namespace)
        if extras and self._subparsers is None:  # a command: nothing is left for a parser above it
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return ns, extras

    def error(self, message: str):
        hints = [f"{old} is now {new}" for old, new in self.renamed.items()
                 if re.search(rf"(?<![\w-]){re.escape(old)}(?![\w-])", message)]
        super().error(message + (f" ({'; '.join(hints)})" if hints else ""))


def renamed(parser: argparse.ArgumentParser, renames: Mapping[str, str]) -> None:
    """Record that the options ``renames`` (old -> new spelling) of ``parser`` were renamed: ``--help``
    says so, and typing an old one gets the new one named in the error."""
    if isinstance(parser, CliParser):
        parser.renamed.update(renames)
    line = "renamed to the library's names: " + ", ".join(f"{old} is {new}" for old, new in renames.items())
    parser.epilog = f"{parser.epilog}; {line}" if parser.epilog else line


def run(parser: argparse.ArgumentParser, argv: list[str] | None, debug: bool = False) -> int:
    """Parse ``argv`` and run the chosen command under the exit-status contract of the module docstring.

    Never raises (``KeyboardInterrupt`` aside): argparse's own exits become
    their status, ``ValueError``/``OSError`` (invalid settings, missing
    files, ports that cannot be opened) one ``prog: error:`` line and 2, any
    other exception one ``internal error`` line and 1. With ``--debug`` the
    traceback is printed too.
    """
    prog = parser.prog
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    debug = debug or bool(getattr(args, "debug", False)) or bool(getattr(args, "sense_debug", False))
    func: Callable[[argparse.Namespace], int] = args.func
    try:
        return int(func(args) or 0)
    except (ValueError, OSError) as exc:
        if debug:
            traceback.print_exc()
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as exc:
        if isinstance(exc.code, int) or exc.code is None:
            return exc.code or 0
        print(f"{prog}: error: {exc.code}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # noqa: BLE001 - the contract: no traceback without --debug
        if debug:
            traceback.print_exc()
        print(f"{prog}: internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", file=sys.stderr)
        return EXIT_FAILED
