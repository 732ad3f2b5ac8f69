"""The stage interface and the registry that builds stages from config.

A stage is built from parameters only (a pydantic `Params` model, unknown keys rejected),
`reset()` creates all state, and `step(frame)` sees only frames up to now and returns a new
frame without mutating its input. A stage that must look ahead declares `delay_frames`.

Stages that need the marker set, the take's rate or the subject's calibration
(`qtm_live.calibration.Calibration`) receive a `StageContext` as the keyword argument `context`.

Starting over on a new stream has one owner, the `Pipeline` (`Pipeline.start_over`): when frame
numbers go backwards (a replay looped, QTM started a new take) and when the runtime sees a new
session or take, it collects every stage's `end_take()` events, then resets every stage (or
hands it the new rate). So a stage never checks its frame numbers for a rewind: within one
stream they increase. Code that steps a stage directly, outside a Pipeline, feeds it one
stream, or calls `reset()` before the next one (or wraps it: `Pipeline([stage])`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

from pydantic import BaseModel, ConfigDict, ValidationError

from qtm_live.calibration import Calibration, as_calibration
from qtm_live.config_io import describe_validation_error
from qtm_live.errors import ConfigError
from qtm_live.frame import Frame
from qtm_live.markerset import MarkerSet, load_markerset
from qtm_live.session import SessionEvent

if TYPE_CHECKING:
    from qtm_live.corrections import OperatorPins
    from qtm_live.stitching.feedback import StitchFeedback


class StageParams(BaseModel):
    """Base of every stage's parameter model: strict, so a typo in config is an error, and
    finite, so that `inf` cannot pass a range check (it passes gt=0) and disable a stage."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


@dataclass
class StageContext:
    """What a stage may know about the session besides its own parameters."""

    markerset: MarkerSet = field(default_factory=load_markerset)
    rate: float = 100.0
    # The subject's calibration (qtm_live.calibration), or None. A labelled trial given here as
    # a Recording is calibrated once, on construction, so every stage sees the same one.
    calibration: Calibration | None = None
    extras: dict[str, Any] = field(default_factory=dict)  # e.g. a loaded model checkpoint

    def __post_init__(self) -> None:
        self.calibration = as_calibration(self.calibration, self.markerset)


class Stage(ABC):
    """One causal processing step of the live pipeline."""

    name: ClassVar[str] = "stage"
    Params: ClassVar[type[StageParams]] = StageParams
    delay_frames: int = 0

    def __init__(self, params: StageParams | None = None, *, context: StageContext | None = None):
        self.params = params if params is not None else self.Params()
        self.context = context if context is not None else StageContext()
        self.reset()

    @abstractmethod
    def reset(self) -> None:
        """Create all state; after reset the stage behaves as if freshly built."""

    @abstractmethod
    def step(self, frame: Frame) -> Frame:
        """Process one frame (never mutate it) and return the frame for the next stage."""

    def end_take(self) -> list[SessionEvent]:
        """The take ended (or the stream starts over): the events of what the stage still held
        (a pass in progress, say), reported before it is reset. Most stages hold none."""
        return []

    def connect(self, source: Stage) -> None:
        """Take evidence from another stage (`evidence_from` in the pipeline config); a stage
        that takes none says so."""
        raise ConfigError(f"stage {self.name} takes no evidence from another stage ({source.name})")

    def connect_feedback(self, source: Stage) -> None:
        """Take the labels a later stage gives each frame, for the frames after it
        (`feedback_from` in the pipeline config); a stage that takes none says so."""
        raise ConfigError(f"stage {self.name} takes no feedback from a later stage ({source.name})")

    def feed_labels_to(self, feedback: StitchFeedback) -> None:
        """After each frame, hand this stage's labels to `feedback` (an earlier stage's
        `feedback_from`); a stage that gives none says so."""
        raise ConfigError(f"stage {self.name} has no labels to feed back")

    def use_operator_pins(self, pins: OperatorPins) -> None:
        """Take the operator's pins (`qtm_live.corrections`), the one set the pipeline's
        correction desk changes (`Pipeline.operator_pins`): the stages that decide a track's
        label keep them; the others need none."""

    def on_rate_change(self, rate: float) -> None:
        """The source's frame rate changed (new take): default is to start over."""
        self.context.rate = rate
        self.reset()


STAGES: dict[str, type[Stage]] = {}


def register_stage(cls: type[Stage]) -> type[Stage]:
    """Class decorator: make a stage buildable from config under `cls.name`."""
    if cls.name in STAGES and STAGES[cls.name] is not cls:
        raise RuntimeError(f"two stages named {cls.name!r}")
    STAGES[cls.name] = cls
    return cls


def build_stage(
    name: str, params: dict[str, Any] | None, context: StageContext, where: str = ""
) -> Stage:
    """Build a registered stage from its config dict; errors name the stage and the key."""
    from qtm_live.stages import catalog  # noqa: F401 - imports every stage module

    cls = STAGES.get(name)
    if cls is None:
        known = ", ".join(sorted(STAGES))
        raise ConfigError(f"{where}unknown stage {name!r} (known: {known})")
    try:
        p = cls.Params.model_validate(params or {})
    except ValidationError as exc:
        raise ConfigError(describe_validation_error(f"{where}stage {name}", exc)) from None
    return cls(p, context=context)
