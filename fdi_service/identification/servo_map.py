"""Which servo output drives which part of the aircraft.

Parts are named in the pilot's terms: ``elevator``, ``throttle`` (the engine), ``rudder``,
``aileron`` (one output for both) or ``aileron_left`` / ``aileron_right`` (two outputs, so a
left and a right failure can be told apart). ArduPilot's SERVOn_FUNCTION numbers are accepted
too (4 aileron, 19 elevator, 21 rudder, 70 throttle, 77/78 elevon left/right). An elevon pair is
split back into the elevator and aileron commands the autopilot mixed: elevator = (L + R)/2,
aileron = (L - R)/2 (in PWM offsets from centre).

Where the map comes from, in order: an explicit ``--servos`` flag, the log's SERVOn_FUNCTION
parameters (PARAM_VALUE in a tlog, PARM in a .bin) or PX4's PWM_MAIN_FUNCn and CA_SV_CSn_TYPE
(a ULog's parameters), else an error naming what is missing.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

#: ArduPilot SERVOn_FUNCTION values we understand -> part name.
FUNCTIONS: dict[int, str] = {
    4: "aileron",
    19: "elevator",
    21: "rudder",
    70: "throttle",
    77: "elevon_left",
    78: "elevon_right",
}
#: PX4 CA_SV_CSn_TYPE (control surface of servo n+1) -> part; a single motor is the throttle.
PX4_SURFACES: dict[int, str] = {
    1: "aileron_left",
    2: "aileron_right",
    3: "elevator",
    4: "rudder",
    5: "elevon_left",
    6: "elevon_right",
    15: "aileron",
}
PX4_MOTORS = range(101, 113)  # PWM_MAIN_FUNCn: motor 1..12
PX4_SERVOS = range(201, 209)  # servo 1..8
#: Other SERVOn_FUNCTION values an output that drives one of PARTS cannot have (motors of a
#: multicopter or quadplane, a disabled output), and the throttle's split motors, which it can.
OTHER_FUNCTIONS: dict[int, str] = {
    0: "disabled",
    **{33 + i: f"motor {1 + i}" for i in range(8)},
    73: "throttle left",
    74: "throttle right",
    75: "tilt motor front left",
    76: "tilt motor front right",
    **{82 + i: f"motor {9 + i}" for i in range(4)},
}
#: The SERVOn_FUNCTION values each part may have.
PART_FUNCTIONS: dict[str, frozenset[int]] = {
    "elevator": frozenset({19}),
    "rudder": frozenset({21}),
    "throttle": frozenset({70, 73, 74}),
    "aileron": frozenset({4}),
    "aileron_left": frozenset({4}),
    "aileron_right": frozenset({4}),
    "elevon_left": frozenset({77}),
    "elevon_right": frozenset({78}),
}
PARTS = ("elevator", "throttle", "rudder", "aileron", "aileron_left", "aileron_right")
ELEVONS = ("elevon_left", "elevon_right")
#: What a pilot calls each part in an alert.
PART_LABELS = {
    "elevator": "elevator",
    "throttle": "engine/throttle",
    "rudder": "rudder",
    "aileron": "ailerons",
    "aileron_left": "left aileron",
    "aileron_right": "right aileron",
}


class ServoMapError(ValueError):
    """A servo map that cannot be used; the message names the entry."""


@dataclass(frozen=True)
class ServoMap:
    """servo number (1-based) -> part, and where the map came from."""

    outputs: Mapping[int, str]
    source: str  # "flag", "parameters" or "file"

    @property
    def servos(self) -> tuple[int, ...]:
        return tuple(sorted(self.outputs))

    @property
    def channels(self) -> tuple[str, ...]:
        """The command-path channels, elevons already split into elevator and aileron."""
        parts = [self.outputs[s] for s in self.servos]
        if set(ELEVONS) <= set(parts):
            parts = [p for p in parts if p not in ELEVONS] + ["elevator", "aileron"]
        return tuple(parts)

    def channels_of(self, servo: int) -> tuple[str, ...]:
        """The command-path channels servo ``servo`` drives (an elevon drives two)."""
        part = self.outputs[servo]
        return ("elevator", "aileron") if part in ELEVONS else (part,)

    def channel_values(self, pwm: Mapping[int, Any]) -> dict[str, Any]:
        """PWM per servo -> value per channel (elevons split back into their two commands):
        one step's floats (the monitor), or each servo's array of steps (a log read whole),
        with the same arithmetic on every element."""
        by_part = {self.outputs[s]: _as_float(pwm[s]) for s in self.servos if s in pwm}
        if set(ELEVONS) <= set(by_part):
            left, right = by_part.pop("elevon_left"), by_part.pop("elevon_right")
            by_part["elevator"] = (left + right) / 2.0
            by_part["aileron"] = 1500.0 + (left - right) / 2.0
        return by_part

    def as_table(self) -> dict[str, str]:
        return {str(s): self.outputs[s] for s in self.servos}


def _as_float(value: Any) -> Any:
    """A PWM as a float, or an array of them as a float array (a copy)."""
    return value.astype(float) if isinstance(value, np.ndarray) else float(value)


def _part(text: str, entry: str) -> str:
    text = text.strip().lower()
    if text.isdigit():
        number = int(text)
        if number not in FUNCTIONS:
            known = ", ".join(f"{k} {v}" for k, v in FUNCTIONS.items())
            raise ServoMapError(f"servo map entry {entry!r}: function {number} unknown ({known})")
        return FUNCTIONS[number]
    if text not in PARTS and text not in ELEVONS:
        raise ServoMapError(
            f"servo map entry {entry!r}: part {text!r} unknown "
            f"(one of {', '.join(PARTS + ELEVONS)} or a SERVOn_FUNCTION number)"
        )
    return text


def parse_servo_map(text: str, source: str = "flag") -> ServoMap:
    """``"2:elevator,3:throttle,4:rudder,5:aileron_left,6:aileron_right"`` (or numbers)."""
    outputs: dict[int, str] = {}
    for entry in (e for e in text.split(",") if e.strip()):
        servo_text, colon, part_text = entry.partition(":")
        if not colon:
            raise ServoMapError(f"servo map entry {entry!r} must be SERVO:PART")
        try:
            servo = int(servo_text)
        except ValueError as exc:
            raise ServoMapError(f"servo map entry {entry!r}: {servo_text!r} is no number") from exc
        if not 1 <= servo <= 16:
            raise ServoMapError(f"servo map entry {entry!r}: servo must be 1..16")
        if servo in outputs:
            raise ServoMapError(f"servo map entry {entry!r}: servo {servo} given twice")
        outputs[servo] = _part(part_text, entry)
    return _checked(outputs, source)


def servo_map_from_parameters(params: Mapping[str, float]) -> ServoMap | None:
    """From SERVOn_FUNCTION parameters; None when the log carries none we understand.

    Two outputs with function 4 (aileron) become aileron_left (the lower servo number, the
    ArduPilot convention for a left/right pair) and aileron_right.
    """
    outputs: dict[int, str] = {}
    for n in range(1, 17):
        value = params.get(f"SERVO{n}_FUNCTION")
        if value is not None and int(value) in FUNCTIONS:
            outputs[n] = FUNCTIONS[int(value)]
    if not outputs:
        return None
    ailerons = [s for s, p in sorted(outputs.items()) if p == "aileron"]
    if len(ailerons) == 2:
        outputs[ailerons[0]], outputs[ailerons[1]] = "aileron_left", "aileron_right"
    return _checked(outputs, "parameters")


def function_contradiction(part: str, function: int) -> str | None:
    """What an output of SERVOn_FUNCTION ``function`` drives where that is not ``part`` (another
    part, a lift motor, nothing); None where it may drive ``part`` or the function is one the
    monitor does not know (a pass-through, a flap)."""
    known = {**FUNCTIONS, **OTHER_FUNCTIONS}
    if function not in known or function in PART_FUNCTIONS[part]:
        return None
    return known[function]


def px4_function_contradiction(part: str, function: int, params: Mapping[str, float]) -> str | None:
    """As :func:`function_contradiction`, for PX4's PWM_MAIN_FUNCn: a motor that is not the
    throttle, a servo whose CA_SV_CSn_TYPE is another surface (or the other side), nothing."""
    if function == 0:
        return "disabled"
    if function in PX4_MOTORS:
        return None if part == "throttle" else f"motor {function - PX4_MOTORS.start + 1}"
    if function not in PX4_SERVOS:
        return None  # a function the monitor does not know
    index = function - PX4_SERVOS.start
    surface = PX4_SURFACES.get(int(params.get(f"CA_SV_CS{index}_TYPE", -1)))
    one_aileron = "aileron" in (surface, part)  # one output for both: either side's part
    sides = surface is not None and surface.startswith("aileron") and part.startswith("aileron")
    if surface is None or surface == part or (one_aileron and sides):
        return None
    return PART_LABELS.get(surface, surface)


_OUTPUT_PARAMETER = re.compile(r"SERVO\d+_FUNCTION|PWM_MAIN_FUNC\d+|CA_SV_CS\d+_TYPE")


def output_parameter(name: str) -> bool:
    """Whether :func:`contradictions` reads parameter ``name``: SERVOn_FUNCTION, PWM_MAIN_FUNCn,
    CA_SV_CSn_TYPE."""
    return bool(_OUTPUT_PARAMETER.fullmatch(name))


def contradictions(servo_map: ServoMap, params: Mapping[str, float]) -> list[str]:
    """Where a log's own parameters (ArduPilot's SERVOn_FUNCTION, PX4's PWM_MAIN_FUNCn) say an
    output of ``servo_map`` drives something else (:func:`function_contradiction`,
    :func:`px4_function_contradiction`): one line per output."""
    found = []
    for servo, part in sorted(servo_map.outputs.items()):
        for name in (f"SERVO{servo}_FUNCTION", f"PWM_MAIN_FUNC{servo}"):
            value = params.get(name, math.nan)
            if not math.isfinite(value):
                continue
            function = int(value)
            if name.startswith("SERVO"):
                drives = function_contradiction(part, function)
            else:
                drives = px4_function_contradiction(part, function, params)
            if drives is not None:
                found.append(f"servo {servo} is {drives} ({name} {function}) there, not {part}")
    return found


def servo_map_from_px4_parameters(params: Mapping[str, float]) -> ServoMap | None:
    """From PX4 1.13+ PWM_MAIN_FUNCn and CA_SV_CSn_TYPE (main outputs = actuator_outputs
    instance 0, output n = servo n); None when the log has no PWM_MAIN_FUNCn."""
    functions = {n: int(params[f"PWM_MAIN_FUNC{n}"]) for n in range(1, 17)
                 if f"PWM_MAIN_FUNC{n}" in params}  # fmt: skip
    if not functions:
        return None
    outputs: dict[int, str] = {}
    for n, function in functions.items():
        if function in PX4_SERVOS:
            part = PX4_SURFACES.get(int(params.get(f"CA_SV_CS{function - 201}_TYPE", 0)))
            if part is not None:
                outputs[n] = part
    motors = [n for n, function in functions.items() if function in PX4_MOTORS]
    if len(motors) > 1:  # a VTOL's lift motors and its pusher are not told apart by PX4
        raise ServoMapError(f"{len(motors)} motors on the main outputs: which is the throttle?")
    outputs.update({n: "throttle" for n in motors})
    return _checked(outputs, "parameters")


def _checked(outputs: dict[int, str], source: str) -> ServoMap:
    if not outputs:
        raise ServoMapError("servo map is empty: give at least one SERVO:PART")
    parts = list(outputs.values())
    for part in set(parts):
        if parts.count(part) > 1:
            raise ServoMapError(f"servo map: part {part!r} is given to more than one servo")
    elevons = [p for p in parts if p in ELEVONS]
    if len(elevons) == 1:
        raise ServoMapError(f"servo map: {elevons[0]} needs its pair ({', '.join(ELEVONS)})")
    if elevons and {"elevator", "aileron", "aileron_left", "aileron_right"} & set(parts):
        raise ServoMapError("servo map: elevons and separate elevator/aileron servos at once")
    if "aileron" in parts and {"aileron_left", "aileron_right"} & set(parts):
        raise ServoMapError("servo map: 'aileron' and 'aileron_left/right' at once")
    return ServoMap(outputs=dict(outputs), source=source)


def servo_map_from_table(table: Mapping[str, str]) -> ServoMap:
    """The [servos] table of an identified airframe file."""
    return parse_servo_map(",".join(f"{k}:{v}" for k, v in table.items()), source="file")


def parameters_from_messages(messages: Iterable[tuple[str, float]]) -> dict[str, float]:
    """(name, value) pairs (PARAM_VALUE or PARM) -> the last value of each parameter."""
    return {name: float(value) for name, value in messages}
