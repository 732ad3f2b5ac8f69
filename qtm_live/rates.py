"""The frame rates qtm-live accepts, and the narrower range its accuracy is stated for.

Stages size their buffers by the rate (a window of seconds is rate x seconds frames), so a
file or a QTM claiming 1e7 Hz would ask for gigabytes: rates outside `MIN_RATE_HZ` ..
`MAX_RATE_HZ` are refused where they enter (C3D POINT:RATE, the RT parameter XML's
General/Frequency). QTM itself runs passive markers at up to a few kHz. Within that range
everything runs, but the labeller is trained at 100 Hz and its accuracy is measured from 50 to
250 Hz only (synthetic takes at 100 Hz, real takes at 100-240 Hz).
"""

from __future__ import annotations

import math

MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 5000.0
TRAINED_RATE_HZ = 100.0
STATED_ACCURACY_HZ = (50.0, 250.0)


def rate_error(rate: float) -> str | None:
    """Why `rate` (Hz) is refused, or None when it is accepted."""
    if not math.isfinite(rate):
        return f"{rate:g} Hz is not a finite frame rate"
    if rate <= 0:
        return f"{rate:g} Hz is not positive"
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        return f"{rate:g} Hz is outside the supported {MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz"
    return None


def accuracy_note(rate: float) -> str | None:
    """A warning for an accepted rate outside the range accuracy is stated for, else None."""
    low, high = STATED_ACCURACY_HZ
    if low <= rate <= high:
        return None
    return (
        f"{rate:g} Hz: labelling accuracy is stated for {low:g}-{high:g} Hz only "
        f"(the labeller is trained at {TRAINED_RATE_HZ:g} Hz)"
    )
