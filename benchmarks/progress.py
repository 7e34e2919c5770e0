"""Progress of the long runs (bench, sweeps, soak, fuzz) on stderr: items done of the total, time left.

On a terminal (``stream.isatty()``) a tqdm bar shows the items done of the total, the elapsed
time and the time left. Anywhere else (a CI log, a pipe, a file) it prints plain lines, each
on its own line so that a log shows life without carriage-return noise:

- one when the stage starts: ``quality: 1520 scenario runs``;
- one each time a further tenth is done:
  ``quality: 152/1520 scenario runs (10 %), 98 s, about 880 s left``;
- one when it ends: ``quality: 1520 scenario runs done in 1143 s``, or
  ``quality: stopped at 37/1520 scenario runs after 40 s`` if it ended early (an exception,
  or a loop left before the total).

The time left assumes the remaining items take as long as the average one so far: a run that
starts with its largest items (``quality.run_tasks``) overestimates it at first. The result
tables of the runs go to stdout; nothing here writes there except ``Progress.write``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator, Sized
from types import TracebackType
from typing import IO, Never, TypeVar

from tqdm import tqdm

T = TypeVar("T")

TENTHS = 10  # plain lines between start and end: one per tenth of the total


def _secs(s: float) -> str:
    # Short stages (the speed sizes, a test) would all read "0 s" at whole seconds.
    return f"{s:.1f} s" if s < 10 else f"{s:.0f} s"


class Progress:
    """A stage of ``total`` items: ``update(n)`` as they finish; a context manager that closes it."""

    def __init__(self, desc: str, total: int, unit: str = "items", *,
                 stream: IO[str] | None = None) -> None:
        """Start the stage: a tqdm bar on a terminal ``stream`` (default stderr), else a start line."""
        self.desc = desc
        self.total = max(0, int(total))
        self.unit = unit
        # Looked up at call time, so that a test's captured or replaced stderr is the one used.
        self.stream: IO[str] = stream if stream is not None else sys.stderr
        self.done = 0
        self._t0 = time.monotonic()
        self._next_tenth = 1
        self._closed = False
        self._bar: tqdm[Never] | None = None
        if self.stream.isatty():
            # No rate in the bar: "1.55scenario runs/s" reads worse than done/total and time left.
            self._bar = tqdm(total=self.total, desc=desc, unit=unit, file=self.stream,
                             dynamic_ncols=True, leave=True,
                             bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} {unit} [{elapsed}<{remaining}]")
        else:
            self._line(f"{desc}: {self.total} {unit}")

    def _line(self, text: str) -> None:
        print(text, file=self.stream, flush=True)

    def update(self, n: int = 1) -> None:
        """Count ``n`` more items done (a plain line if that crosses a further tenth of the total)."""
        if n <= 0 or self._closed:
            return
        self.done += n
        if self._bar is not None:
            self._bar.update(n)
            return
        if self.total == 0 or self.done >= self.total:
            return  # the end line says it
        tenth = self.done * TENTHS // self.total
        if tenth >= self._next_tenth:
            # One line even when a big step crosses several tenths at once.
            self._next_tenth = tenth + 1
            elapsed = time.monotonic() - self._t0
            left = elapsed / self.done * (self.total - self.done)
            self._line(f"{self.desc}: {self.done}/{self.total} {self.unit} "
                       f"({100 * self.done // self.total} %), {_secs(elapsed)}, about {_secs(left)} left")

    def write(self, text: str, file: IO[str] | None = None) -> None:
        """Print a result line (default: to stdout) without tearing a tqdm bar on the same terminal."""
        out = file if file is not None else sys.stdout
        if self._bar is not None:
            tqdm.write(text, file=out)
            out.flush()
        else:
            print(text, file=out, flush=True)

    def close(self, ok: bool = True) -> None:
        """End the stage once (later calls do nothing): the end line, or ``stopped at`` if not ``ok``
        or short of the total."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            return
        elapsed = time.monotonic() - self._t0
        if ok and self.done >= self.total:
            self._line(f"{self.desc}: {self.done} {self.unit} done in {_secs(elapsed)}")
        else:
            self._line(f"{self.desc}: stopped at {self.done}/{self.total} {self.unit} "
                       f"after {_secs(elapsed)}")

    def __enter__(self) -> Progress:
        """The stage itself."""
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        """Close it; an exception (propagated) ends it as ``stopped at``."""
        self.close(ok=exc_type is None)


def track(items: Iterable[T], desc: str, *, total: int | None = None, unit: str = "items",
          stream: IO[str] | None = None) -> Iterator[T]:
    """Yield ``items`` unchanged, counting each as done once the consumer asks for the next one.

    ``total`` defaults to ``len(items)``; it is required for an iterable without a length
    (``pool.imap``, a generator).
    """
    if total is None:
        if not isinstance(items, Sized):
            raise TypeError(f"track({desc!r}): total is required for an iterable without len()")
        total = len(items)
    with Progress(desc, total, unit, stream=stream) as p:
        for x in items:
            yield x
            p.update()
