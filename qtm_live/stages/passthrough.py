"""The trivial stage: returns its input. Keeps the runtime testable without algorithms."""

from __future__ import annotations

from qtm_live.frame import Frame
from qtm_live.stages.base import Stage, register_stage


@register_stage
class PassThrough(Stage):
    name = "passthrough"

    def reset(self) -> None:
        pass

    def step(self, frame: Frame) -> Frame:
        return frame
