"""Accumulated left/right evidence for the tracked pelvis, in log-odds units.

Positive means the current assignment (which waist is left) is right. Each frame adds a clipped
amount, the total is clipped so a long confident run can still be overturned by a sustained
run of contrary evidence, and the sides are swapped when the total drops below -flip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class SideEvidence:
    total: float = 0.0
    source: str = "none"
    per_step: float = 1.0
    ceiling: float = 30.0
    flip: float = 3.0

    def start(self, value: float, source: str) -> bool:
        """Evidence at first detection; returns True if the waists must be swapped."""
        swap = value < 0
        self.total = min(abs(value), self.ceiling)
        self.source = source
        return swap

    def add(self, value: float, source: str) -> bool:
        """Add one observation; returns True (and re-bases) when the sides must be swapped."""
        v = max(-self.per_step, min(self.per_step, value))
        self.total = max(-self.ceiling, min(self.ceiling, self.total + v))
        if self.total < -self.flip:
            self.total = -self.total
            self.source = f"swapped by {source}"
            return True
        return False

    @property
    def confidence(self) -> float:
        return 1.0 / (1.0 + math.exp(-self.total))
