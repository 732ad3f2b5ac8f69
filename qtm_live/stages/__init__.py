"""Pipeline stages: each a small causal class with `reset()` and `step(frame) -> frame`."""
