"""Progress for the operator, on stderr, only on a terminal: whole jobs and the stages within one.

::

    with Progress("rig export", total=len(takes), unit="take", quiet=args.quiet) as bar:
        bar.stage("T1", "bvh")          # what one job is doing now, beside the bar
        bar.advance()                   # one job done

    on_stage = stage_printer("finalizing T1", quiet=args.quiet)   # for finalize(on_stage=...)

Off when stderr is not a terminal (a log or a pipe gets no bars and no carriage returns) and
with ``-q``. The bar is tqdm's when it is installed, a plain line rewritten in place otherwise.
"""

from __future__ import annotations

import sys
from typing import Callable, TextIO

__all__ = ["Progress", "stage_printer", "progress_wanted"]


def progress_wanted(quiet: int = 0, stream: TextIO | None = None) -> bool:
    """Whether progress is shown: a terminal on ``stream`` (stderr) and no ``-q``."""
    stream = stream or sys.stderr
    return not quiet and bool(getattr(stream, "isatty", lambda: False)())


class Progress:
    """``total`` jobs of ``unit``, with what each running job is doing now (see the module docstring)."""

    def __init__(self, label: str, total: int, unit: str = "take", *, quiet: int = 0, stream: TextIO | None = None):
        self.label, self.total, self.unit = label, total, unit
        self.stream = stream or sys.stderr
        self.enabled = progress_wanted(quiet, self.stream)
        self.done = 0
        self.doing: dict[str, str] = {}
        self._bar = None

    def __enter__(self) -> Progress:
        if self.enabled:
            try:
                from tqdm import tqdm

                self._bar = tqdm(total=self.total, desc=self.label, unit=self.unit, file=self.stream, leave=False)
            except ImportError:
                self._bar = None
            self._draw()
        return self

    def stage(self, job: str, what: str) -> None:
        """Job ``job`` is now at ``what`` (e.g. ``"P01 acoustic"``)."""
        self.doing[job] = what
        self._draw()

    def advance(self, job: str | None = None) -> None:
        """One job done (``job``: which, to take its stage off the line)."""
        self.done += 1
        self.doing.pop(job, None)
        if self._bar is not None:
            self._bar.update(1)
        self._draw()

    def _draw(self) -> None:
        if not self.enabled:
            return
        doing = ", ".join(f"{job}: {what}" for job, what in sorted(self.doing.items()))
        if self._bar is not None:
            self._bar.set_postfix_str(doing[:80], refresh=True)
            return
        line = f"{self.label}: {self.done}/{self.total} {self.unit}(s)" + (f"  {doing}" if doing else "")
        print(f"\r{line[:150]:<150}", end="", file=self.stream, flush=True)

    def __exit__(self, *exc: object) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.close()
        else:
            print("\r" + " " * 150 + "\r", end="", file=self.stream, flush=True)


def stage_printer(label: str, *, quiet: int = 0, stream: TextIO | None = None) -> Callable[[str | None], None] | None:
    """An ``on_stage(name)`` callback that shows ``label: name`` in place; ``on_stage(None)`` clears it.

    None when progress is off (finalize then runs without a callback).
    """
    stream = stream or sys.stderr
    if not progress_wanted(quiet, stream):
        return None

    def on_stage(name: str | None) -> None:
        text = "" if name is None else f"{label}: {name.replace('_', ' ')}"
        print(f"\r{text[:150]:<150}" + ("" if name is not None else "\r"), end="", file=stream, flush=True)

    return on_stage
