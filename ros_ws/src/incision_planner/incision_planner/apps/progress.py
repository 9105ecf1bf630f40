"""Progress of the command-line apps on stderr: a tqdm bar on a terminal, a few summary lines elsewhere.

A log file or a pipe never gets a bar (its carriage returns): there, a run of jobs writes a line at each
quarter of its total and at its end, not one per job.
"""

from __future__ import annotations

import sys
from typing import Any, TextIO


class Progress:
    """``progress(done, total, elapsed_s)`` callbacks of one app: each run of jobs (a plan, a study's rollouts,
    a scene's build steps) is a bar of its own, or up to ``lines`` summary lines off a terminal.

    Parameters
    ----------
    what : the bar's label (e.g. "rollouts").   stream : where it writes (default stderr).
    quiet : write nothing.   lines : summary lines of a run off a terminal (its last at 100 %).
    """

    def __init__(self, what: str, stream: TextIO | None = None, quiet: bool = False, lines: int = 4) -> None:
        self.what, self.quiet, self.lines = what, quiet, max(1, lines)
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self._bar: Any = None  # tqdm.tqdm of the run under way (on a terminal)
        self._run: tuple[int, int] = (0, -1)  # (total, done) of the run under way
        self._written = 0  # summary lines of the run under way

    def __call__(self, done: int, total: int, elapsed_s: float, label: str = "") -> None:
        """``done`` of ``total`` jobs after ``elapsed_s`` seconds (a ``done`` that goes back starts a new run);
        ``label`` names the step under way (shown on the bar)."""
        if self.quiet or total <= 0:
            return
        run_total, run_done = self._run
        if total != run_total or done < run_done:
            self.close()
        self._run = (total, done)
        if self.tty:
            self._update_bar(done, total, label)
            return
        mark = done * self.lines // total  # the summary lines this run should have written by now
        if mark > self._written:
            self._written = mark
            left = f", ~{elapsed_s / done * (total - done):.1f} s left" if 0 < done < total else ""
            step = f" ({label})" if label else ""
            print(f"{self.what}: {done}/{total} ({100 * done // total} %) in {elapsed_s:.1f} s{left}{step}",
                  file=self.stream, flush=True)

    def _update_bar(self, done: int, total: int, label: str) -> None:
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=self.what, file=self.stream, unit="job", dynamic_ncols=True,
                             leave=True)
        if label:
            self._bar.set_postfix_str(label, refresh=False)
        self._bar.update(done - self._bar.n)

    def close(self) -> None:
        """End the run under way (its bar stays on the screen); the next call starts a new one."""
        if self._bar is not None:
            self._bar.close()
        self._bar, self._run, self._written = None, (0, -1), 0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
