"""The `tdec` command line's argument types and its parser: every bad input is one line and exit 2.

argparse prints a usage error as the whole usage block, then the error; ``OneLineParser`` prints the
error alone, with where to read more, so a wrong name, type or range reads like tdec's own refusals
(``UserError``). The type functions check ranges where the value is parsed, so nothing starts, and no
run folder is written, on a value that cannot be used.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from typing import Any, NoReturn


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr, then exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {' '.join(message.split())} (see {self.prog} --help)\n")


def count(minimum: int) -> Callable[[str], int]:
    """An integer argument of at least ``minimum``."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below {minimum}: it must be {minimum} or more")
        return value
    parse.__name__ = "count"
    return parse


def number(minimum: float = -math.inf, above: bool = False) -> Callable[[str], float]:
    """A finite float argument of at least ``minimum`` (strictly above it with ``above``)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if value < minimum or (above and value == minimum):
            raise argparse.ArgumentTypeError(f"{value:g} must be {'above' if above else 'at least'} {minimum:g}")
        return value
    parse.__name__ = "number"
    return parse


def json_object(text: str) -> dict[str, Any]:
    """A JSON object argument (``'{"drive": "differential"}'``); empty text is the empty object."""
    if not text.strip():
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise argparse.ArgumentTypeError(f"{text!r} is not JSON ({err.msg} at character {err.pos})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"{text!r} is not a JSON object ({{\"name\": value, ...}})")
    return value


def refuse(message: str) -> NoReturn:
    """A bad setting found after parsing: one line on stderr and exit status 2 (a usage error, as argparse's)."""
    print(" ".join(message.split()), file=sys.stderr)
    raise SystemExit(2)
