"""What PX4 calls each actuator output, from the parameters stored in a ULog (pure).

PX4 1.13 and later assign a function to every output with ``PWM_MAIN_FUNCn`` / ``PWM_AUX_FUNCn``
(also ``PWM_AUX_FUNCn`` on FMU boards with IO): 101-112 are motors, 201-208 servos, and the
servo's control surface comes from ``CA_SV_CSk_TYPE`` (k = servo number - 1). Older PX4 versions
name their outputs in the airframe's mixer file, which the log does not hold: then nothing is
known and the reason says so.
"""

from __future__ import annotations

from collections.abc import Mapping

SURFACE_TYPES: dict[int, str] = {
    1: "left aileron",
    2: "right aileron",
    3: "elevator",
    4: "rudder",
    5: "left elevon",
    6: "right elevon",
    7: "left V-tail",
    8: "right V-tail",
    9: "left flap",
    10: "right flap",
    11: "airbrake",
    12: "custom",
    13: "left A-tail",
    14: "right A-tail",
    15: "single channel aileron",
    16: "steering wheel",
    17: "left spoiler",
    18: "right spoiler",
}
FIXED_FUNCTIONS: dict[int, str] = {
    1: "constant min",
    2: "constant max",
    400: "landing gear",
    401: "parachute",
    402: "RC roll",
    403: "RC pitch",
    404: "RC throttle",
    405: "RC yaw",
    406: "RC flaps",
    420: "gimbal roll",
    421: "gimbal pitch",
    422: "gimbal yaw",
}
GROUPS = ("MAIN", "AUX")


def function_name(function: int, params: Mapping[str, float]) -> str | None:
    """The name of output function ``function``; None for a disabled output (0)."""
    if function == 0:
        return None
    if 101 <= function <= 112:
        return f"motor {function - 100}"
    if 201 <= function <= 208:
        servo = function - 200
        surface = SURFACE_TYPES.get(int(params.get(f"CA_SV_CS{servo - 1}_TYPE", 0)))
        return f"servo {servo}" + (f" ({surface})" if surface else "")
    return FIXED_FUNCTIONS.get(function, f"function {function}")


def output_names(params: Mapping[str, float]) -> tuple[dict[str, str], str]:
    """({"main1": "motor 1", "main2": "servo 1 (left elevon)", ...}, where the names came from)."""
    names: dict[str, str] = {}
    for group in GROUPS:
        for index in range(1, 17):
            function = params.get(f"PWM_{group}_FUNC{index}")
            if function is None:
                continue
            name = function_name(int(function), params)
            if name is not None:
                names[f"{group.lower()}{index}"] = name
    if names:
        return names, "PWM_MAIN_FUNCn / PWM_AUX_FUNCn and CA_SV_CSn_TYPE parameters"
    autostart = params.get("SYS_AUTOSTART")
    return names, (
        "no PWM_MAIN_FUNCn / PWM_AUX_FUNCn parameters in the log: this PX4 names its outputs in "
        f"the mixer of airframe SYS_AUTOSTART={int(autostart) if autostart else 'unknown'}"
    )
