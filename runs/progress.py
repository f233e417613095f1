"""Progress of a long step (a sweep, an ensemble, the paper's study, an export, figures) on stderr.

On a terminal it is a tqdm bar; anywhere else (a log file, CI, a pipe) plain lines, one at the start,
one at most every ``every`` seconds while it runs and one at the end::

    gearrattle: sweep: 0/20 cases
    gearrattle: sweep: 7/20 cases, 1 failed, 21 s elapsed, ~39 s left
    gearrattle: sweep: 20/20 cases, 1 failed, 58 s

    with Progress(len(cases), "ensemble", unit="run") as bar:
        for case in cases:
            ...
            bar.update(failed=n_failed)
"""
from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Counts ``total`` units of work done under ``desc``; ``enabled=False`` prints nothing."""

    def __init__(self, total: int, desc: str, *, unit: str = "case", initial: int = 0, enabled: bool = True,
                 stream=None, every: float = 10.0):
        self.total, self.desc, self.unit, self.every = int(total), desc, unit, float(every)
        self.done, self.failed, self._initial = int(initial), 0, int(initial)
        self.stream = sys.stderr if stream is None else stream
        self.enabled = bool(enabled) and self.total > 0 and self.stream is not None
        self._bar = None
        self._t0 = self._last = time.monotonic()
        if not self.enabled:
            return
        if getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm
            self._bar = tqdm(total=self.total, initial=self.done, desc=desc, unit=unit, dynamic_ncols=True,
                             file=self.stream)
        else:
            self._line(final=False)

    def update(self, n: int = 1, *, failed: int | None = None) -> None:
        """``n`` more units done; ``failed``: the running count of failed ones, when it changed."""
        if failed is not None:
            self.failed = int(failed)
        self.done += n
        if not self.enabled:
            return
        if self._bar is not None:
            if self.failed:
                self._bar.set_postfix(failed=self.failed, refresh=False)
            self._bar.update(n)
        elif time.monotonic() - self._last >= self.every:
            self._line(final=False)

    def note(self, message: str) -> None:
        """A line about the step (kept above the bar on a terminal)."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.write(f"gearrattle: {message}", file=self.stream)
        else:
            print(f"gearrattle: {message}", file=self.stream, flush=True)

    def close(self) -> None:
        if not self.enabled:
            return
        self.enabled = False
        if self._bar is not None:
            self._bar.close()
        else:
            self._line(final=True)

    def _line(self, *, final: bool) -> None:
        self._last = now = time.monotonic()
        elapsed = now - self._t0
        parts = [f"{self.done}/{self.total} {self.unit}s"]
        if self.failed:
            parts.append(f"{self.failed} failed")
        if final:
            parts.append(f"{elapsed:.0f} s")
        elif self.done > self._initial:     # the rate of this run: units done before it took no time
            parts.append(f"{elapsed:.0f} s elapsed")
            if self.done < self.total:
                parts.append(f"~{elapsed / (self.done - self._initial) * (self.total - self.done):.0f} s left")
        print(f"gearrattle: {self.desc}: {', '.join(parts)}", file=self.stream, flush=True)

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
