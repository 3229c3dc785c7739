"""A small progress bar for long batched searches, sweeps and designs.

Library code reports progress through `Progress`; it prints nothing unless enabled,
either per call (`Progress(..., enabled=True)`) or for the whole process with
`set_progress(True)` (which the `jaxroll` command does). Output goes to stderr, so it
never mixes with results printed on stdout (`jaxroll plan --json`).

    with Progress(total=10_000, desc="lifting loops", unit="loops") as bar:
        for chunk in chunks:
            ...
            bar.update(len(chunk))
"""

import os
import sys
import time
from collections.abc import Iterable, Iterator
from typing import IO, TypeVar

_T = TypeVar("_T")
_ENABLED = False


def set_progress(enabled: bool) -> bool:
    """Turn progress bars on or off for this process (default off). Returns the
    previous setting."""
    global _ENABLED
    old, _ENABLED = _ENABLED, bool(enabled)
    return old


def progress_enabled() -> bool:
    """Whether progress bars print by default (`set_progress`)."""
    return _ENABLED


def _format_rate(rate: float) -> str:
    if rate >= 100:
        return f"{rate:,.0f}"
    if rate >= 1:
        return f"{rate:.1f}"
    return f"{rate:.3g}"


def _format_time(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.1f}s"
    m, s = divmod(int(round(seconds)), 60)
    if m < 60:
        return f"{m}m{s:02d}s"
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m"


class Progress:
    """A progress bar with counts, rate and elapsed/remaining time, on stderr.

    **Arguments:**
    - `total`: number of items (None when unknown: counts and rate only).
    - `desc`: a short label; `unit`: the items' name ("loops", "pairs").
    - `enabled`: print or not; default `progress_enabled()` (off in library calls).
    - `file`: where to write (default `sys.stderr`).
    - `min_interval`: seconds between redraws.

    On a terminal the bar redraws in place; otherwise (a log file, a CI job) it
    writes a line at most every `min_interval` seconds and a last line on `close`.
    """

    def __init__(
        self,
        total: int | None = None,
        desc: str = "",
        unit: str = "it",
        *,
        enabled: bool | None = None,
        file: IO[str] | None = None,
        width: int = 24,
        min_interval: float | None = None,
    ):
        self.total = None if total is None else int(total)
        self.desc = desc
        self.unit = unit
        self.enabled = _ENABLED if enabled is None else bool(enabled)
        self.file = sys.stderr if file is None else file
        self.width = int(width)
        self.count = 0
        self._start = time.perf_counter()
        self._last = -float("inf")
        isatty = getattr(self.file, "isatty", lambda: False)
        try:
            self._tty = bool(isatty()) and os.environ.get("TERM") != "dumb"
        except (ValueError, OSError):
            self._tty = False
        if min_interval is None:
            min_interval = 0.1 if self._tty else 5.0
        self.min_interval = float(min_interval)
        self._closed = False
        self._drawn = -1

    # ----------------------------------------------------------------- drawing

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self._start

    def line(self) -> str:
        """The current bar as text (without a newline)."""
        elapsed = self.elapsed
        rate = self.count / elapsed if elapsed > 0 else 0.0
        head = f"{self.desc}: " if self.desc else ""
        tail = f"{_format_rate(rate)} {self.unit}/s, {_format_time(elapsed)}"
        if self.total:
            frac = min(1.0, self.count / self.total)
            filled = int(round(frac * self.width))
            bar = "#" * filled + "-" * (self.width - filled)
            left = (self.total - self.count) / rate if rate > 0 else float("nan")
            eta = "" if left != left else f" (~{_format_time(left)} left)"
            return (
                f"{head}[{bar}] {self.count:,}/{self.total:,} {self.unit} "
                f"{100 * frac:3.0f}% | {tail}{eta if self.count < self.total else ''}"
            )
        return f"{head}{self.count:,} {self.unit} | {tail}"

    def _draw(self, final: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if not final and now - self._last < self.min_interval:
            return
        if final and not self._tty and self._drawn == self.count:
            return  # that line is already in the log
        self._last = now
        self._drawn = self.count
        if self._tty:
            end = "\n" if final else ""
            self.file.write("\r\x1b[2K" + self.line() + end)
        else:
            self.file.write(self.line() + "\n")
        self.file.flush()

    # --------------------------------------------------------------------- use

    def update(self, n: int = 1) -> None:
        """Count `n` more items done."""
        self.count += int(n)
        self._draw()

    def close(self) -> None:
        """Draw the final state (once)."""
        if not self._closed:
            self._closed = True
            self._draw(final=True)

    def __enter__(self) -> "Progress":
        self._draw()
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress(
    iterable: Iterable[_T],
    total: int | None = None,
    desc: str = "",
    unit: str = "it",
    *,
    enabled: bool | None = None,
    sizes: Iterable[int] | None = None,
) -> Iterator[_T]:
    """Iterate over `iterable` with a `Progress` bar. `total` defaults to
    `len(iterable)`; `sizes`, if given, is how many items each element counts for
    (e.g. the size of each batch)."""
    if total is None:
        try:
            total = len(iterable)  # type: ignore[arg-type]
        except TypeError:
            total = None
    size_iter = None if sizes is None else iter(sizes)
    with Progress(total, desc, unit, enabled=enabled) as bar:
        for item in iterable:
            yield item
            bar.update(1 if size_iter is None else next(size_iter))
