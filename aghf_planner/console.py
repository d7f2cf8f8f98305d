"""What the console scripts share: an argument parser that raises, and a main that turns the
expected errors into one line on stderr and an exit code, never a traceback."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from types import ModuleType


class UsageError(Exception):
    """A command-line argument is malformed (exit 2)."""


class MissingExtraError(UsageError, ImportError):
    """An optional dependency is not installed (exit 2); the message names the extra for it."""


def import_extra(module: str, extra: str, purpose: str) -> ModuleType:
    """``import module``, or a :class:`MissingExtraError` saying which extra installs it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        raise MissingExtraError(f"{purpose} needs {module.split('.')[0]}, which is not installed: "
                                f"pip install 'aghf_planner[{extra}]'") from exc


class ArgumentParser(argparse.ArgumentParser):
    """argparse that raises :class:`UsageError` instead of printing usage and exiting."""

    def error(self, message: str) -> None:
        raise UsageError(message)


def console_main(prog: str, run: Callable[[Sequence[str] | None], int],
                 argv: Sequence[str] | None, expected: tuple[type[BaseException], ...]) -> None:
    """Run ``run(argv)`` and exit with its code; ``expected`` errors and OSError exit 2."""
    try:
        code = run(argv)
    except (UsageError, *expected) as exc:
        print(f'{prog}: error: {exc}', file=sys.stderr)
        code = 2
    except BrokenPipeError:  # the reader of stdout went away (e.g. piped into head)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = 1
    except OSError as exc:
        print(f'{prog}: error: {exc.filename or ""}: {exc.strerror or exc}', file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        code = 130
    sys.exit(code)
