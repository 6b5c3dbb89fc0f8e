"""Progress bars on stderr: the one helper every long job uses (a design's PSO moves, a
Monte Carlo campaign's runs).

:func:`progress_bar` gives

- a `tqdm <https://tqdm.github.io>`_ bar redrawn in place when the stream is a terminal;
- plain lines, no carriage return, when it is not (a CI log, ``2> file``): one when a
  tenth of the work more is done, and one at the end, each in tqdm's format;
- nothing at all when ``enabled`` is False (``--quiet``).

Results never go through it: the bar is for people watching, stdout is for the result.

>>> import io
>>> log = io.StringIO()  # not a terminal: plain lines
>>> with progress_bar(4, desc="evaluate", unit="run", stream=log) as bar:
...     bar.update(2)
...     bar.update(2)
>>> [line.split("|")[0] for line in log.getvalue().splitlines()]
['evaluate:  50%', 'evaluate: 100%']
"""

from __future__ import annotations

import os
import sys
import time
from typing import IO

from tqdm import tqdm

__all__ = ["ProgressBar", "progress_bar"]


class ProgressBar:
    """A bar that counts to ``total``: :meth:`update` by a step, :meth:`update_to` an
    absolute count, :meth:`set_postfix` the text after the counts; a context manager that
    closes it. This base class shows nothing (the bar of a quiet run)."""

    def __init__(self, total: int, initial: int = 0):
        self.total = max(int(total), 0)
        self.n = int(initial)

    def update(self, n: int = 1) -> None:
        """Count ``n`` more units done."""
        self.n += int(n)

    def update_to(self, n: int) -> None:
        """Set the count of units done to ``n`` (a PSO iteration number, say)."""
        self.update(int(n) - self.n)

    def set_postfix(self, text: str) -> None:
        """Text shown after the counts (best cost so far, violation, ...)."""

    def close(self) -> None:
        """End the bar (a terminal's gets its newline); a second call does nothing."""

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _TerminalBar(ProgressBar):
    """tqdm's bar, redrawn in place."""

    def __init__(self, total: int, desc: str, unit: str, initial: int, stream: IO[str]):
        super().__init__(total, initial)
        try:
            size = os.get_terminal_size(stream.fileno())
        except (AttributeError, OSError, ValueError):
            size = None
        # a terminal that gives no size (0 x 0, as some containers' do) would hide the bar
        shape = {"dynamic_ncols": True} if size and size.columns and size.lines else {}
        self._bar = tqdm(
            total=self.total,
            initial=self.n,
            desc=desc,
            unit=unit,
            file=stream,
            leave=True,
            **(shape or {"ncols": 80, "nrows": 24}),
        )

    def update(self, n: int = 1) -> None:
        super().update(n)
        self._bar.update(int(n))

    def set_postfix(self, text: str) -> None:
        self._bar.set_postfix_str(text, refresh=False)

    def close(self) -> None:
        self._bar.close()


class _LineBar(ProgressBar):
    """A line per tenth of the total, and one at the end, in tqdm's format."""

    def __init__(self, total: int, desc: str, unit: str, initial: int, stream: IO[str]):
        super().__init__(total, initial)
        self._desc, self._unit, self._stream = desc, unit, stream
        self._postfix = ""
        self._t0, self._initial = time.perf_counter(), self.n
        self._tenth = self._tenths()  # the tenth last written
        self._written = self.n  # the count last written
        self._closed = False

    def _tenths(self) -> int:
        return min(10 * self.n // self.total, 10) if self.total else 10

    def update(self, n: int = 1) -> None:
        super().update(n)
        if self._tenths() > self._tenth:
            self._write()

    def set_postfix(self, text: str) -> None:
        self._postfix = text

    def _write(self) -> None:
        line = tqdm.format_meter(
            self.n,
            self.total or None,
            time.perf_counter() - self._t0,
            prefix=self._desc,
            unit=self._unit,
            postfix=self._postfix or None,
            ascii=True,
            initial=self._initial,
        )
        self._stream.write(line + "\n")
        self._stream.flush()
        self._tenth, self._written = self._tenths(), self.n

    def close(self) -> None:
        if not self._closed and self.n != self._written:
            self._write()  # where a job that stopped between two tenths got to
        self._closed = True


def progress_bar(
    total: int,
    *,
    desc: str,
    unit: str = "it",
    enabled: bool = True,
    initial: int = 0,
    stream: IO[str] | None = None,
) -> ProgressBar:
    """A progress bar counting to ``total`` units on ``stream`` (default: stderr).

    Parameters
    ----------
    total : int
        Units of work (PSO iterations, Monte Carlo runs).
    desc : str
        Label before the bar (``"design"``, ``"evaluate"``).
    unit : str
        Name of one unit in the rate (``"it"``, ``"run"``).
    enabled : bool
        False: a bar that shows nothing (``--quiet``).
    initial : int
        Units already done (a resumed run).
    stream : text stream, optional
        Where the bar goes; sys.stderr when not given. A terminal gets tqdm's bar redrawn
        in place, anything else plain lines.
    """
    if not enabled:
        return ProgressBar(total, initial)
    stream = sys.stderr if stream is None else stream
    tty = getattr(stream, "isatty", None)
    if tty is not None and tty():
        return _TerminalBar(total, desc, unit, initial, stream)
    return _LineBar(total, desc, unit, initial, stream)
