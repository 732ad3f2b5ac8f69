"""The accepted frame-rate range and the accuracy note (issue 20, item 3)."""

from __future__ import annotations

import pytest

from qtm_live.rates import MAX_RATE_HZ, MIN_RATE_HZ, accuracy_note, rate_error


@pytest.mark.parametrize("rate", [MIN_RATE_HZ, 50.0, 100.0, 240.0, MAX_RATE_HZ])
def test_supported_rates_are_accepted(rate):
    assert rate_error(rate) is None


@pytest.mark.parametrize(
    ("rate", "words"),
    [
        (1e7, "1e+07 Hz is outside the supported 1-5000 Hz"),
        (MAX_RATE_HZ * 1.0001, "is outside"),
        (0.999, "0.999 Hz is outside"),
        (0.0, "0 Hz is not positive"),
        (-100.0, "-100 Hz is not positive"),
        (float("nan"), "nan Hz is not a finite frame rate"),
        (float("inf"), "inf Hz is not a finite frame rate"),
    ],
)
def test_other_rates_are_refused_with_a_reason(rate, words):
    assert rate_error(rate) == words or words in rate_error(rate)


def test_accuracy_note_outside_50_to_250_hz():
    assert accuracy_note(50.0) is None and accuracy_note(250.0) is None
    assert accuracy_note(1000.0) == (
        "1000 Hz: labelling accuracy is stated for 50-250 Hz only (the labeller is trained at 100 Hz)"
    )
    assert accuracy_note(25.0).startswith("25 Hz: labelling accuracy is stated for 50-250 Hz")
