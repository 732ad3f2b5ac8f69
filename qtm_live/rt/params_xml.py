"""The General and 3D parameter XML of the QTM RT protocol (what `getparameters` returns).

Field names follow QTM's 1.25 output as the Qualisys C++ SDK's fixtures show it:
`General/Frequency`, `The_3D/AxisUpwards`, `CalibrationTime`, `Labels` (count), one `Label`
per label (`Name`, `RGBColor` decimal with red in bits 0-7, `Trajectory_Type`) and
`Bones/Bone` with `From`, `To`, `Color` attributes. Pure: strings in, strings out.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass, field

from qtm_live.rates import rate_error
from qtm_live.rt.codec import PayloadError

DEFAULT_VERSION = "1.25"
DEFAULT_RGB = 0x00FF00  # QTM draws unnamed labels green; any colour would do
SECTIONS = ("general", "3d")


def rgb_to_qtm(rgb: Sequence[int]) -> int:
    """(r, g, b) 0-255 -> QTM's decimal colour (red in bits 0-7, green 8-15, blue 16-23)."""
    r, g, b = (int(v) & 0xFF for v in rgb)
    return r | (g << 8) | (b << 16)


def qtm_to_rgb(value: int) -> tuple[int, int, int]:
    return (value & 0xFF, (value >> 8) & 0xFF, (value >> 16) & 0xFF)


@dataclass(frozen=True)
class Label:
    name: str
    rgb: int = DEFAULT_RGB
    trajectory_type: str = "Measured"


@dataclass(frozen=True)
class Bone:
    from_label: str
    to_label: str
    color: int = 0xFFFFFF


@dataclass(frozen=True)
class TakeParameters:
    """What a client learns from `getparameters general 3d`: rate, axis, labels, bones.
    `frequency` is None when parsed XML had no General section."""

    frequency: float | None
    labels: tuple[Label, ...] = ()
    bones: tuple[Bone, ...] = ()
    axis_up: str = "+Z"
    calibration_time: str = ""
    capture_time_s: float | None = None
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def label_names(self) -> list[str]:
        return [lab.name for lab in self.labels]

    @classmethod
    def simple(
        cls,
        frequency: float,
        names: Sequence[str],
        *,
        colors_rgb: Sequence[Sequence[int]] | None = None,
        bones: Sequence[tuple[str, str]] = (),
        axis_up: str = "+Z",
        capture_time_s: float | None = None,
    ) -> TakeParameters:
        """Parameters from plain label names, optional (r, g, b) colours and bone pairs."""
        if colors_rgb is not None and len(colors_rgb) != len(names):
            raise ValueError(f"{len(colors_rgb)} colours for {len(names)} labels")
        labels = tuple(
            Label(n, rgb_to_qtm(colors_rgb[i]) if colors_rgb is not None else DEFAULT_RGB)
            for i, n in enumerate(names)
        )
        return cls(
            frequency=float(frequency),
            labels=labels,
            bones=tuple(Bone(a, b) for a, b in bones),
            axis_up=axis_up,
            capture_time_s=capture_time_s,
        )


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else repr(float(value))


def _sub(parent: ET.Element, tag: str, text: str) -> ET.Element:
    el = ET.SubElement(parent, tag)
    el.text = text
    return el


def build_parameters_xml(
    params: TakeParameters,
    sections: Sequence[str] = SECTIONS,
    *,
    version: str = DEFAULT_VERSION,
) -> str:
    """The XML QTM sends for `getparameters <sections>`; sections is any of 'general', '3d'
    (an empty selection gives the bare root, as QTM does for a component it does not have)."""
    root = ET.Element(f"QTM_Parameters_Ver_{version}")
    if "general" in sections:
        general = ET.SubElement(root, "General")
        _sub(general, "Frequency", _number(params.frequency or 0))
        if params.capture_time_s is not None:
            _sub(general, "Capture_Time", f"{params.capture_time_s:.3f}")
        _sub(general, "Start_On_External_Trigger", "False")
    if "3d" in sections:
        the3d = ET.SubElement(root, "The_3D")
        _sub(the3d, "AxisUpwards", params.axis_up)
        _sub(the3d, "CalibrationTime", params.calibration_time)
        _sub(the3d, "Labels", str(len(params.labels)))
        for lab in params.labels:
            el = ET.SubElement(the3d, "Label")
            _sub(el, "Name", lab.name)
            _sub(el, "RGBColor", str(int(lab.rgb)))
            _sub(el, "Trajectory_Type", lab.trajectory_type)
        bones = ET.SubElement(the3d, "Bones")
        for bone in params.bones:
            ET.SubElement(
                bones,
                "Bone",
                {"From": bone.from_label, "To": bone.to_label, "Color": str(bone.color)},
            )
    return ET.tostring(root, encoding="unicode")


def _int_field(el: ET.Element | None, where: str, default: int | None = None) -> int:
    if el is None or el.text is None:
        if default is not None:
            return default
        raise PayloadError(f"parameters XML: {where} is missing")
    try:
        return int(el.text.strip())
    except ValueError:
        raise PayloadError(f"parameters XML: {where} is not an integer: {el.text!r}") from None


def parse_parameters_xml(text: str) -> TakeParameters:
    """Parse QTM's General/3D parameter XML; a malformed document raises PayloadError naming
    the field."""
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise PayloadError(f"parameters XML is not well formed: {exc}") from None
    if not root.tag.startswith("QTM_Parameters_Ver_"):
        raise PayloadError(
            f"parameters XML root is <{root.tag}>, expected <QTM_Parameters_Ver_...>"
        )
    frequency = None
    capture = None
    general = root.find("General")
    if general is not None:
        f = general.find("Frequency")
        if f is None or not (f.text or "").strip():
            raise PayloadError("parameters XML: General/Frequency is missing")
        try:
            frequency = float(f.text)
        except ValueError:
            raise PayloadError(
                f"parameters XML: General/Frequency {f.text!r} is not a number"
            ) from None
        bad_rate = rate_error(frequency)
        if bad_rate is not None:
            raise PayloadError(f"parameters XML: General/Frequency {bad_rate}")
        ct = general.find("Capture_Time")
        if ct is not None and ct.text:
            try:
                capture = float(ct.text)
            except ValueError:
                capture = None
    labels: list[Label] = []
    bones: list[Bone] = []
    axis_up, calibration_time = "+Z", ""
    the3d = root.find("The_3D")
    if the3d is not None:
        axis_up = (the3d.findtext("AxisUpwards") or "+Z").strip()
        calibration_time = (the3d.findtext("CalibrationTime") or "").strip()
        for i, el in enumerate(the3d.findall("Label")):
            name = el.findtext("Name")
            if name is None:
                raise PayloadError(f"parameters XML: The_3D/Label[{i}] has no Name")
            labels.append(
                Label(
                    name=name,
                    rgb=_int_field(el.find("RGBColor"), f"The_3D/Label[{i}]/RGBColor", DEFAULT_RGB),
                    trajectory_type=(el.findtext("Trajectory_Type") or "Measured").strip(),
                )
            )
        count = the3d.find("Labels")
        if count is not None and _int_field(count, "The_3D/Labels") != len(labels):
            raise PayloadError(
                f"parameters XML: The_3D/Labels says {count.text.strip()} but {len(labels)} "
                "Label elements follow"
            )
        for i, el in enumerate(the3d.findall("Bones/Bone")):
            a, b = el.get("From"), el.get("To")
            if a is None or b is None:
                raise PayloadError(f"parameters XML: The_3D/Bones/Bone[{i}] lacks From or To")
            try:
                color = int(el.get("Color", "16777215"))
            except ValueError:
                raise PayloadError(
                    f"parameters XML: The_3D/Bones/Bone[{i}] Color is not an integer"
                )
            bones.append(Bone(a, b, color))
    return TakeParameters(
        frequency=frequency,
        labels=tuple(labels),
        bones=tuple(bones),
        axis_up=axis_up,
        calibration_time=calibration_time,
        capture_time_s=capture,
    )
