"""Progress bars (tqdm, on stderr) for BC epochs, adversarial iterations and evaluation episodes.

Bars show only on a terminal (``disable=None``); logs and CI get the plain log lines instead.
``TQDM_DISABLE=1`` turns them off, like any tqdm option set through ``TQDM_*`` variables.
"""

from __future__ import annotations

import sys

from tqdm import tqdm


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
