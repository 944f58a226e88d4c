"""What every TakkTile transport (I2C, CAN) hands to the array logic: one raw cycle of every cell, in layout order."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from hal.takktile.mpl115a2 import Coefficients


@dataclass(kw_only=True, eq=False)
class RawCycle:
    """Counts of one sampling cycle. ``present[i]`` False: cell i gave nothing this cycle (its counts are meaningless)."""

    padc: NDArray[np.uint16]
    tadc: NDArray[np.uint16]
    present: NDArray[np.bool_]
    timestamp_s: float  # time.monotonic() of the sample on this host
    dropped_before: int = 0  # cycles lost on the link just before this one
    link_seq: int = -1  # the link's own sequence number of this cycle (CAN bridge: 8-bit seq), -1 where none
    # coefficients learnt (or withdrawn, None) since the previous cycle, by taxel index
    coefficient_updates: dict[int, Coefficients | None] = field(default_factory=dict)

    @classmethod
    def empty(cls, n: int, timestamp_s: float) -> RawCycle:
        return cls(
            padc=np.zeros(n, dtype=np.uint16), tadc=np.zeros(n, dtype=np.uint16), present=np.zeros(n, dtype=bool),
            timestamp_s=timestamp_s,
        )


class Transport(Protocol):
    """A TakkTile link. ``open`` returns the coefficients per taxel (None: cell absent); ``next_cycle`` blocks at most
    ``timeout_s`` and returns None when no cycle completed in that time."""

    def open(self) -> list[Coefficients | None]: ...

    def next_cycle(self, timeout_s: float) -> RawCycle | None: ...

    def close(self) -> None: ...

    def stats(self) -> dict[str, Any]: ...
