"""What the ``laeo-data`` and ``laeo`` command lines share: exit codes, the usage-error type,
integer argument parsing, the one-line error report around a subcommand and where results go
(``--out DIR`` / ``--project-results``) and the check of dataset-name arguments."""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

EXIT_RUNTIME = 1
EXIT_USAGE = 2
#: A closed output pipe (``laeo-data list | head``): quiet, 128 + SIGPIPE like coreutils.
EXIT_BROKEN_PIPE = 141


class UsageError(Exception):
    """A bad command-line argument, found before any work starts (exit status 2)."""


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse ``type`` accepting whole numbers ``>= low``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


def one_line(err: BaseException) -> str:
    """The error's message on one line (a KeyError's key without its repr quotes)."""
    message = err.args[0] if isinstance(err, KeyError) and err.args else err
    return " ".join(str(message).split()) or type(err).__name__


def run_command(
    prog: str, args: argparse.Namespace, runtime_errors: tuple[type[BaseException], ...]
) -> int:
    """Run ``args.func(args)``; report a usage or runtime error as one line on stderr.

    Returns 0 on success (or the subcommand's own status), ``EXIT_USAGE`` for a
    :class:`UsageError`, ``EXIT_RUNTIME`` for one of ``runtime_errors``, 130 on Ctrl-C and,
    without a word, ``EXIT_BROKEN_PIPE`` when the reader of stdout went away. The
    traceback is printed too when ``args.debug`` is set; any other exception propagates.
    """
    error: BaseException
    try:
        status = args.func(args)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler
        return 0 if status is None else int(status)
    except BrokenPipeError:  # `laeo-data list | head`: the reader left; stop quietly
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # nothing more to flush at exit
        return EXIT_BROKEN_PIPE
    except UsageError as err:
        code, error = EXIT_USAGE, err
    except runtime_errors as err:
        code, error = EXIT_RUNTIME, err
    except KeyboardInterrupt:
        print(f"{prog} {args.command}: interrupted", file=sys.stderr)
        return 130
    if args.debug:
        traceback.print_exception(error)
    print(f"{prog} {args.command}: error: {one_line(error)}", file=sys.stderr)
    return code


def add_results_options(parser: argparse.ArgumentParser, project: str) -> None:
    """``--out DIR`` (default ``$LAEO_RESULTS_DIR`` or ``~/.laeo/results``) or
    ``--project-results`` (the checkout's ``project`` folder, e.g. ``docs/results``): where a
    command writes its results; :func:`results_out` reads them back."""
    group = parser.add_mutually_exclusive_group()
    group.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="results folder (default $LAEO_RESULTS_DIR or ~/.laeo/results)",
    )
    group.add_argument(
        "--project-results",
        action="store_const",
        const=project,
        default=None,
        help=f"write the project's own results: {project}/ of this source checkout",
    )


def results_out(args: argparse.Namespace) -> Path:
    """The results folder :func:`add_results_options` chose; ``UsageError`` when
    ``--project-results`` is given outside a source checkout or the folder is a file."""
    from laeo_data import paths

    if args.project_results is not None:
        checkout = paths.checkout_dir()
        if checkout is None:
            raise UsageError(
                "--project-results writes into a source checkout of laeo, and this one is "
                "installed from a wheel; pass --out DIR"
            )
        out = checkout / args.project_results
    else:
        out = Path(args.out).expanduser() if args.out is not None else paths.results_dir()
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file, not a directory; pass a directory path")
    return out


def check_dataset_names(names: Sequence[str]) -> None:
    """``UsageError`` (with a did-you-mean) for the first name that is not a named dataset."""
    from laeo_data import paths, recipes

    known = recipes.known_names()
    for name in names:
        if name not in known:
            raise UsageError(
                f"{name!r} is not a named dataset{paths.did_you_mean(name, known)}; "
                "`laeo-data list` shows them"
            )
