"""Progress bars (tqdm, on stderr) for BC epochs, adversarial iterations and evaluation episodes.

Bars show only on a terminal (``disable=None``); logs and CI get the plain log lines instead.
``TQDM_DISABLE=1`` turns them off, like any tqdm option set through ``TQDM_*`` variables.
Output that is not a terminal carries no ANSI escape codes, whoever writes them (:func:`plain_output`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import sys
from collections.abc import Iterator

from tqdm import tqdm

# CSI sequences (colours, cursor moves), OSC sequences (titles, links), then any other escape
# (ESC, intermediate bytes, a final byte: charset choices, keypad modes).
_ANSI = re.compile(r"\x1b(?:\[[0-?]*[ -/]*[@-~]|\][^\x07\x1b]*(?:\x07|\x1b\\)|[ -/]*[0-~])")


def strip_ansi(text: str) -> str:
    """``text`` without ANSI escape sequences."""
    return _ANSI.sub("", text)


class _Plain:
    """A text stream that drops ANSI escape sequences from what is written to it."""

    def __init__(self, stream):
        self.wrapped = stream

    def write(self, text: str) -> int:
        self.wrapped.write(strip_ansi(text))
        return len(text)

    def writelines(self, lines) -> None:
        for line in lines:
            self.write(line)

    def isatty(self) -> bool:
        return False

    def __getattr__(self, name: str):
        return getattr(self.wrapped, name)


def _stream_handlers() -> Iterator[logging.StreamHandler]:
    loggers = [logging.getLogger(), *logging.Logger.manager.loggerDict.values()]
    for logger in loggers:
        for h in getattr(logger, "handlers", ()):  # placeholders have none
            if isinstance(h, logging.StreamHandler):
                yield h


def _piped(stream) -> bool:
    try:
        return stream is not None and not stream.isatty()
    except (AttributeError, ValueError):  # no isatty, or closed
        return False


@contextlib.contextmanager
def plain_output() -> Iterator[None]:
    """No ANSI escape codes in stdout or stderr where they are not a terminal, for the block.

    Libraries colour their lines whether or not anyone will see the colours: TorchRL's logger
    writes green escape codes to stdout even into a pipe or a log file. Inside the block,
    ``sys.stdout`` and ``sys.stderr`` that are not terminals drop escape sequences from whatever
    is written to them, and so do logging handlers made before the block on those streams (they
    hold the stream itself). ``NO_COLOR=1`` is set, unless set already, for libraries and child
    processes that honour it. Everything is put back at the end.
    """
    swapped = {}
    for name in ("stdout", "stderr"):
        stream = getattr(sys, name)
        if _piped(stream) and not isinstance(stream, _Plain):
            swapped[name] = (stream, _Plain(stream))
    if not swapped:
        yield
        return
    os.environ.setdefault("NO_COLOR", "1")
    plain = {id(old): new for old, new in swapped.values()}
    for name, (_, new) in swapped.items():
        setattr(sys, name, new)
    for h in _stream_handlers():
        if id(h.stream) in plain:
            h.setStream(plain[id(h.stream)])
    try:
        yield
    finally:
        for name, (old, new) in swapped.items():
            if getattr(sys, name) is new:
                setattr(sys, name, old)
        ours = {id(new) for _, new in swapped.values()}
        for h in _stream_handlers():
            if id(h.stream) in ours:
                h.setStream(h.stream.wrapped)


def bar(total: int, desc: str, unit: str = "it", initial: int = 0, disable: bool = False) -> tqdm:
    """A progress bar to stderr, hidden when stderr is not a terminal (or when ``disable``),
    cleared when done."""
    return tqdm(
        total=total, desc=desc, unit=unit, initial=initial, disable=True if disable else None, leave=False,
        file=sys.stderr,
    )  # fmt: skip


def log_line(msg: str) -> None:
    """A progress line to stderr that does not break a bar being drawn."""
    tqdm.write(msg, file=sys.stderr)
    sys.stderr.flush()
