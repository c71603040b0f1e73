"""Ground-truth records kept out of the garbage collector's sight (:class:`Records`).

The simulated rig keeps a record of every pulse edge (360 a second at 360 fps) and every
audio block it played, for the truth files and the tests. As objects (dataclass instances)
they are containers the cyclic garbage collector tracks, so every full collection walks all
of them: after a few minutes at 360 fps, 100,000 records and a collection of about 60 ms,
during which the GIL is held and the headsets' JACK callback (in the same process) cannot
run. That is a late cycle, an xrun, for every client of the JACK server: an overflow in the
recorder that the simulator caused. Kept as plain tuples of numbers and strings, which
CPython stops tracking once it has seen them, a record costs a collection nothing::

    truth = Records(PulseTruth)
    truth.append(PulseTruth("pulse", 0, 0.0, 0))    # stored as a tuple
    truth[-1].genlock_index                          # a PulseTruth again, built on access
    [r for r in truth if r.fault == ""]             # iteration too
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Sequence
from typing import Generic, TypeVar, overload

__all__ = ["Records"]

T = TypeVar("T")


class Records(Sequence[T], Generic[T]):
    """A list of dataclass records stored as tuples; appending is safe from one thread while others read."""

    def __init__(self, cls: type[T]) -> None:
        self._cls = cls
        self._names = tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]
        self._rows: list[tuple] = []

    def append(self, record: T) -> None:
        self._rows.append(tuple(getattr(record, n) for n in self._names))

    def __len__(self) -> int:
        return len(self._rows)

    @overload
    def __getitem__(self, index: int) -> T: ...

    @overload
    def __getitem__(self, index: slice) -> list[T]: ...

    def __getitem__(self, index):
        if isinstance(index, slice):
            return [self._cls(*row) for row in self._rows[index]]
        return self._cls(*self._rows[index])

    def __iter__(self) -> Iterator[T]:
        for row in self._rows[:]:  # a snapshot: the simulator appends while a reader iterates
            yield self._cls(*row)

    def __repr__(self) -> str:
        return f"Records({self._cls.__name__}, {len(self)} rows)"
