"""Redundant measurements of one quantity, tested against each other (pure numpy, no I/O).

An autopilot streams several measurements of the same quantity: two or three IMUs' gyros, the
pitot's airspeed beside the airspeed triangle (GPS ground velocity minus the autopilot's wind
estimate), the barometer's altitude beside the GPS altitude. Each *pair* relates a unit to a
reference, ``first ~ scale * second(k - lag) + offset``, with the scale and lag fitted on nominal
flight. Two IMUs are not mounted exactly alike: each gyro axis of one also sees a per cent or two
of the other's other axes (misalignment and cross-axis sensitivity), so a gyro pair carries the
rest of its reference's rate vector too, ``+ sum_j c_j * second_j(k - lag)``: in a 1.8 rad/s roll
2 % of p is 35 mrad/s on r, five of the differences' spreads. And the coupling is a property of
the installation, which changes when the autopilot is remounted or recalibrated (on ALFA's
Carbon Z yaw rate on roll rate is 0.000 in every July flight and 0.028-0.033 in every September
and October one). So the fitted coefficients are the prior of a small Kalman filter that goes on
estimating this flight's baseline and coupling together, ``d(k) = m + delta . w(k) + noise``
(``w`` the reference unit's rate vector), from the quiet samples only, as the baseline alone did.
Learnt mostly in straight flight, the coupling is least certain in a turn, where its error at
the turn's rates stands every sample of a window off alike: a coupled pair's window spread adds
that uncertainty, ``w' P w`` (:func:`_coupling_spread`).

Online, the difference ``d(k)`` is compared with its own slowly tracked baseline ``m`` (so a
different offset on another day is not a fault): for each window of the last ``k`` steps
the mean departure is whitened by that window's nominal spread, ``z_k = (mean_k(d) - m) /
sd_k``. This is the generalised likelihood ratio for a step of unknown size that began up to
``k_max`` steps ago, ``max_k z_k**2`` (the windowed form of the GLR the response test uses);
the baseline is frozen while the statistic stands at or over the pair's ``quiet_limit``
(identify sets it at a quarter of the threshold its first calibration gave, and the threshold
again on the statistic the detector computes with that limit). A slow drift (a
baro drifting 0.5 m/s, a pitot falling 1 m/s each second) departs less in any one window than
the nominal wander of the pair does for several seconds, so a *drift pair* tests the same
difference by Page's two-sided CUSUM of one window's z instead (:func:`_cusum_step`): nothing
while the departures stay within an allowance, then their sum on the side they keep to. A pitot
with water in its line reads erratically about the right value, which no window's mean shows;
a *roughness pair* tests, with the same baseline, windows and whitening, the square of the
difference's change between consecutive samples, ``c(j) = (d(j) - d(j-1))**2``, and only its
departures upward (:func:`roughness`): the triangle is smooth from one pitot sample to the
next, so noise of std ``s`` on the pitot adds ``2 s**2`` to the mean of ``c``. Its spread is
the nominal one throughout, and each ``c`` is capped, so that one transient sample does not
stand for noise.

The window spreads ``sd_k`` are measured on nominal flight, not derived from one sample's
sigma, because the differences are coloured (a 2.5 Hz airspeed held on a 10 Hz grid, slow
wind-estimate errors). The threshold comes from a stated false-alarm rate per flight hour by
the Gaussian tail of ``z`` (:func:`threshold_for_rate`), and is checked against the closest
approach of held-out nominal flights.

Which unit of two is at fault: the one whose own residual against an independent reference
moved since the onset. For gyros the reference is the attitude kinematics: the Euler angles'
change over the interval (ATTITUDE) against each unit's body rates carried through the
kinematic equations and integrated over the same interval. The pitot and the barometer are
the single unit of their pair: their reference (the triangle, GPS) is not a sensor the owner
replaces, so a disagreement names them. So is the autopilot's attitude estimate (ATTITUDE)
against the second one (AHRS2): with two estimates the one named is the one the autopilot
flies on and the monitor reads, a choice the data of two units cannot make.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from operator import mul
from typing import Any

import numpy as np

from fdi_service.estimation.chisquare import norm

AIR_DENSITY = 1.225  # kg/m^3, sea level: the pitot's indicated airspeed
SEA_LEVEL_PA = 101325.0
GYRO_AXES = ("p", "q", "r")


def gyro_quantity(axis: str) -> str:
    """The quantity a gyro axis's pairs test: "gyro q"."""
    return f"gyro {axis}"


QUIET_SHARE = 0.25  # of the first calibrated threshold: the pair's quiet_limit (see the doc)
SIGMA_FLOOR = 1.0  # the running sigma of a pair never falls under this part of the nominal
# A quiet sample moves a step pair's running variance as if it stood at most this many running
# sigmas off: a slow departure (a pitot falling 1 m/s each second) would otherwise widen the
# spread it is measured by as fast as it departs (3 s of that fall took the pitot's spread
# against its own pressure from 0.10 to 0.29 m/s), while a rougher day's difference still
# widens it. Not the pitot drift pair's: its CUSUM adds a gust's departures up, and its spread
# widening with them keeps them from piling up (clipped, the pushover of 07-18-16-22 came to
# 0.90 of its threshold in the leave-one-out, against 0.65). The baro drift pair's is
# (_steady_drift): its difference has no gusts, and a step widened it by 8 % unclipped.
VARIANCE_CLIP = 3.0
# A drift pair's running sigma never rises over this many of its nominal sigmas. Unbounded, it
# widened with a slow drift as fast as the drift departed (a baro drifting 0.5 m/s for 52 s on
# ALFA's 10-18-11-03: from 1.0 to 11 m), the departures it whitens stayed under 3.6 sigmas and
# the CUSUM at 0: a drift not found in its first seconds never was. In the nominal parts of the
# 17 ALFA flights it reached at most 2.09 (baro / GPS, at that flight's arming) and 1.36 (pitot
# / triangle): a flight nearly twice as rough as those still widens it freely.
DRIFT_SPREAD_CAP = 4.0
KINEMATIC_PRE_STEPS = 40  # steps of attitude before the onset the kinematic drift is fitted on
# A gyro unit that gives itself away is named so before the kinematics are asked (they judge a
# drift, which a stuck or noisy unit need not have). Stuck (or reading 0): this many fresh
# samples since the onset, all of one value, the other unit's not; in nominal flight no unit of
# ALFA's 17 flights repeated one value over 14 samples (7,062 windows of 1.5 s). Noisy: the
# units' ratio of roughness (mean square change from one sample to the next) changed by a
# factor over e**OWN_ROUGHNESS_LOG from the 4 s that ended OWN_GAP_STEPS before the onset (a
# noise is found some 0.7 s after it began) to the steps since. In nominal flight the same
# windows passed e**1 in 6 of 6,960 (sd 0.12-0.17 per axis, at most e**1.29, on p): where a bias
# meets one, the roughness names a unit at random, not the kinematics. A noise of 0.05 rad/s takes
# q and r past e**1 in 80 % of the windows, p (0.085 rad/s of roughness of its own) in 21 %.
OWN_STUCK_SAMPLES = 5
OWN_ROUGHNESS_LOG = 1.0
OWN_GAP_STEPS = 10
CLEAR_WINDOW = 3  # samples: the window whose mean must be back at the baseline to clear
# A quiet spell may hold one sample out of its band in every CLEAR_EXIT_EVERY of its samples
# (over its last clear_steps steps) and still clear: a nominal difference leaves a 3-spread band
# now and then (its tails are heavier than a Gaussian's; two IMUs' sampling beats), and a spell
# restarted by each such sample outlasted its fault by seconds. A fault that stays is out in
# most samples; a pair sampled under a third of the steps (the pitot) gets no exit in its spell.
CLEAR_EXIT_EVERY = 8
# A coupled pair's baseline walks this many times faster (in variance) than an uncoupled one's
# follows: with the coupling beside it, a baseline walking as slowly left a slow shift of the
# difference to the longest window (closest approach of ALFA's held-out flights 0.78 at 1x,
# 0.71 at 10x).
BASELINE_WALK = 10.0
IMU_UNITS = ("IMU 1", "IMU 2", "IMU 3")
#: HIGHRES_IMU is named by its message: ArduPilot and PX4 send it from whichever IMU they fly on
#: (the primary), so it may repeat one of the numbered units; identify tells which it is. An
#: autopilot that sends it for more than one IMU (its id field) gives HIGHRES_IMU 2 and 3.
HIGHRES_UNIT = "HIGHRES_IMU"
HIGHRES_UNITS = (HIGHRES_UNIT, "HIGHRES_IMU 2", "HIGHRES_IMU 3")
GYRO_UNITS = (*IMU_UNITS, *HIGHRES_UNITS)
#: Each gyro unit's grid signals begin with this prefix ("imu2_q", "himu_ms", "himu2_ms").
GYRO_PREFIX = {
    "IMU 1": "imu1",
    "IMU 2": "imu2",
    "IMU 3": "imu3",
    HIGHRES_UNIT: "himu",
    "HIGHRES_IMU 2": "himu2",
    "HIGHRES_IMU 3": "himu3",
}
ATTITUDE_ANGLES = ("roll", "pitch")  # the attitude estimates' pairs, ATTITUDE / AHRS2
PITOT = "pitot"  # the pitot's airspeed as the autopilot reports it (VFR_HUD)
PITOT_PRESSURE = "pitot pressure"  # the pitot's own pressure: the same sensor as its airspeed
BARO_QUANTITY = "baro altitude"  # the baro's quantity, against the GPS altitude

#: Signal name -> sources (as in fdi_service.identification.signals), one unit per signal, so
#: that the grid keeps every unit apart. IMU 1 is SCALED_IMU where sent, else RAW_IMU (the
#: same first IMU in ArduPilot, in mrad/s); IMU 2 and 3 are SCALED_IMU2/3. A DataFlash log
#: writes the IMUs as message types IMU, IMU2, IMU3 (older ArduPilot) or as instances of one
#: IMU type ("IMU[1]": instance 1, the second IMU; a plain "IMU" source reads instance 0), gyros
#: in rad/s and TimeUS in microseconds. HIGHRES_IMU sends rad/s, stamped time_usec.
UNIT_SIGNALS: dict[str, tuple[str, ...]] = {
    **{f"imu1_{a}": (f"SCALED_IMU.{f}gyro*0.001", f"RAW_IMU.{f}gyro*0.001", f"IMU.Gyr{f.upper()}")
       for a, f in zip(GYRO_AXES, "xyz", strict=True)},
    **{f"imu2_{a}": (f"SCALED_IMU2.{f}gyro*0.001", f"IMU2.Gyr{f.upper()}",
                     f"IMU[1].Gyr{f.upper()}") for a, f in zip(GYRO_AXES, "xyz", strict=True)},
    **{f"imu3_{a}": (f"SCALED_IMU3.{f}gyro*0.001", f"IMU3.Gyr{f.upper()}",
                     f"IMU[2].Gyr{f.upper()}") for a, f in zip(GYRO_AXES, "xyz", strict=True)},
    **{f"himu_{a}": (f"HIGHRES_IMU.{f}gyro",) for a, f in zip(GYRO_AXES, "xyz", strict=True)},
    **{f"himu{n}_{a}": (f"HIGHRES_IMU[{n - 1}].{f}gyro",)
       for n in (2, 3) for a, f in zip(GYRO_AXES, "xyz", strict=True)},
    "imu1_ms": ("SCALED_IMU.time_boot_ms", "RAW_IMU.time_usec*0.001", "IMU.TimeUS*0.001"),
    "imu2_ms": ("SCALED_IMU2.time_boot_ms", "IMU2.TimeUS*0.001", "IMU[1].TimeUS*0.001"),
    "imu3_ms": ("SCALED_IMU3.time_boot_ms", "IMU3.TimeUS*0.001", "IMU[2].TimeUS*0.001"),
    "himu_ms": ("HIGHRES_IMU.time_usec*0.001",),
    "himu2_ms": ("HIGHRES_IMU[1].time_usec*0.001",),
    "himu3_ms": ("HIGHRES_IMU[2].time_usec*0.001",),
    # DataFlash ATT is in degrees: the attitude that names a gyro unit on a .bin log
    "att_roll": ("ATTITUDE.roll", "ATT.Roll*0.0174532925"),
    "att_pitch": ("ATTITUDE.pitch", "ATT.Pitch*0.0174532925"),
    "att_yaw": ("ATTITUDE.yaw", "ATT.Yaw*0.0174532925"),
    "ahrs2_roll": ("AHRS2.roll",),
    "ahrs2_pitch": ("AHRS2.pitch",),
    "pitot_airspeed": ("VFR_HUD.airspeed",),
    "pitot_diff_pa": ("SCALED_PRESSURE.press_diff*100",),
    "baro_pa": ("SCALED_PRESSURE.press_abs*100",),
    "gps_alt": ("GPS_RAW_INT.alt*0.001",),
    "gps_vn": ("GLOBAL_POSITION_INT.vx*0.01",),
    "gps_ve": ("GLOBAL_POSITION_INT.vy*0.01",),
    "gps_vd": ("GLOBAL_POSITION_INT.vz*0.01",),
    "wind_dir": ("WIND.direction",),
    "wind_speed": ("WIND.speed",),
    "wind_speed_z": ("WIND.speed_z",),
}  # fmt: skip


def imu_signal(unit: str, axis: str) -> str:
    """The grid signal of one gyro axis of one unit ("IMU 2", "q" -> "imu2_q")."""
    if unit not in GYRO_PREFIX or axis not in GYRO_AXES:
        raise ValueError(f"no gyro signal for unit {unit!r} axis {axis!r}: units {GYRO_UNITS}")
    return f"{GYRO_PREFIX[unit]}_{axis}"


# A servo output among a pair's cross signals: the baro inside the fuselage reads the static
# pressure the propeller's slipstream makes there, so its relation to the GPS altitude carries a
# throttle term. The output is the command path's (by the airframe's servo map), not a unit.
OUTPUT_SIGNAL_PREFIX = "output:"


def output_signal(channel: str) -> str:
    """The cross signal of a servo output channel ("throttle" -> "output:throttle")."""
    return f"{OUTPUT_SIGNAL_PREFIX}{channel}"


def output_channel(name: str) -> str | None:
    """The servo output channel a cross signal is of (None: a unit's signal)."""
    if not name.startswith(OUTPUT_SIGNAL_PREFIX):
        return None
    return name.removeprefix(OUTPUT_SIGNAL_PREFIX)


STAMP_TOLERANCE_MS = 5.0  # two IMU samples are of one instant when stamped this close


def stamp_signal(name: str) -> str | None:
    """The autopilot's time stamp (ms) of a gyro unit's signal ("imu2_q" -> "imu2_ms")."""
    prefix = name.partition("_")[0]
    return f"{prefix}_ms" if prefix in GYRO_PREFIX.values() else None


# ----------------------------------------------------------------------------- derived values
def pitot_pressure_airspeed(diff_pa: np.ndarray | float) -> np.ndarray:
    """Indicated airspeed from the pitot's differential pressure, sqrt(2 dp / rho0)."""
    dp = np.asarray(diff_pa, dtype=float)
    return np.sqrt(2.0 * np.clip(dp, 0.0, None) / AIR_DENSITY)


def baro_altitude(pressure_pa: np.ndarray | float) -> np.ndarray:
    """Pressure altitude of the standard atmosphere (m) from the static pressure."""
    p = np.asarray(pressure_pa, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return 44330.77 * (1.0 - np.power(p / SEA_LEVEL_PA, 0.190263))


def triangle_airspeed(s: Mapping[str, np.ndarray | float]) -> np.ndarray:
    """|v_ground - v_wind|: the GPS velocity (north, east, down) minus the wind the autopilot
    estimates (WIND.direction is where it blows from, in degrees; speed_z positive up)."""
    direction = np.radians(np.asarray(s["wind_dir"], dtype=float))
    speed = np.asarray(s["wind_speed"], dtype=float)
    north = np.asarray(s["gps_vn"], dtype=float) + speed * np.cos(direction)
    east = np.asarray(s["gps_ve"], dtype=float) + speed * np.sin(direction)
    down = np.asarray(s["gps_vd"], dtype=float) + np.asarray(s["wind_speed_z"], dtype=float)
    return np.sqrt(north**2 + east**2 + down**2)


#: Derived measurement -> function of the signals (arrays on the grid or one step's floats).
DERIVED = {
    "pitot_pressure_airspeed": lambda s: pitot_pressure_airspeed(s["pitot_diff_pa"]),
    "triangle_airspeed": triangle_airspeed,
    "baro_altitude": lambda s: baro_altitude(s["baro_pa"]),
}


def scalar_measurement(name: str, signals: Mapping[str, float]) -> float:
    """:func:`measurement` of one step's floats, without numpy (the online path)."""
    get = signals.get
    if name == "triangle_airspeed":
        direction = math.radians(get("wind_dir", math.nan))
        speed = get("wind_speed", math.nan)
        north = get("gps_vn", math.nan) + speed * math.cos(direction)
        east = get("gps_ve", math.nan) + speed * math.sin(direction)
        down = get("gps_vd", math.nan) + get("wind_speed_z", math.nan)
        return math.sqrt(north * north + east * east + down * down)
    if name == "pitot_pressure_airspeed":
        dp = get("pitot_diff_pa", math.nan)
        return math.sqrt(2.0 * max(dp, 0.0) / AIR_DENSITY) if dp == dp else math.nan
    if name == "baro_altitude":
        p = get("baro_pa", math.nan)
        return 44330.77 * (1.0 - (p / SEA_LEVEL_PA) ** 0.190263) if p > 0 else math.nan
    return float(get(name, math.nan))


def measurement(name: str, signals: Mapping[str, np.ndarray | float]) -> np.ndarray:
    """A pair member's value: a grid signal by name, or a derived one (:data:`DERIVED`)."""
    signals = _OrAbsent(signals)
    if name in DERIVED:
        return np.asarray(DERIVED[name](signals), dtype=float)
    return np.asarray(signals[name], dtype=float)


class _OrAbsent(dict):
    """Signals by name; a signal the log does not hold reads NaN (absent)."""

    def __missing__(self, key: str) -> float:
        return math.nan


def euler_rates(
    p: np.ndarray, q: np.ndarray, r: np.ndarray, roll: np.ndarray, pitch: np.ndarray
) -> np.ndarray:
    """Euler-angle rates (roll, pitch, yaw) from body rates: the attitude kinematics."""
    sr, cr = np.sin(roll), np.cos(roll)
    cp = np.cos(pitch)
    cp = np.where(np.abs(cp) < 0.1, np.sign(cp) * 0.1 + (cp == 0) * 0.1, cp)
    tp = np.sin(pitch) / cp
    return np.stack([p + (q * sr + r * cr) * tp, q * cr - r * sr, (q * sr + r * cr) / cp], -1)


# ----------------------------------------------------------------------------- the model
@dataclass(frozen=True)
class RedundantPair:
    """``first ~ scale * second(k - lag) + offset`` for one quantity; the test's figures."""

    quantity: str  # "gyro q", "airspeed", "baro altitude"
    first: str  # unit label of the tested unit ("IMU 2", "pitot", "baro")
    second: str  # unit label of the other ("IMU 1", "triangle", "GPS")
    first_signal: str  # measurement name (a grid signal or a DERIVED one)
    second_signal: str
    scale: float
    offset: float
    lag: int  # steps the second lags the first by
    sigma: float  # one step's spread of the difference about its baseline (nominal)
    windows: tuple[int, ...]  # steps of each window of the step test
    window_ratio: tuple[float, ...]  # each window mean's spread over the running sigma
    threshold: float  # on max_k z_k**2
    start_limit: float  # |baseline - offset| at the start beyond which the pair disagrees
    frozen_samples: int = 0  # a first unit repeating one value this often is stuck (0: off)
    single: bool = False  # the first is the only sensor of the pair (pitot, baro)
    min_second: float = -math.inf  # the pair tests only while the second reads above this
    sample_on: str = "both"  # which unit's fresh sample makes a sample of the difference
    cross_signals: tuple[str, ...] = ()  # the reference unit's other axes (gyro pairs)
    cross: tuple[float, ...] = ()  # their coefficients in the relation (cross-axis coupling)
    # each cross signal's least value in the relation (none: -inf): the throttle's slipstream
    # at the baro is nil below a knee, where the term reads the knee
    cross_floors: tuple[float, ...] = ()
    coupling_sd: float = 0.0  # spread of one installation's coefficients about them (0: fixed)
    drift: float = 0.0  # > 0: a CUSUM of the first window's z with this allowance (0: step test)
    roughness: bool = False  # the test is of (d(j) - d(j-1))**2, upward only (noise)
    quiet_limit: float = math.inf  # the baseline follows a statistic under this (inf: always)
    # the gain a step of a first-order low-pass the second unit's reading goes through before it
    # is compared (1: as read): the autopilot filters the pitot's pressure into its airspeed
    smoothing: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 < self.smoothing <= 1.0:
            raise ValueError(f"{self.label}: smoothing {self.smoothing} is not in (0, 1]")
        if len(self.cross) != len(self.cross_signals):
            raise ValueError(
                f"{self.label}: {len(self.cross)} cross coefficients for "
                f"{len(self.cross_signals)} cross signals {self.cross_signals}"
            )
        if self.cross_floors and len(self.cross_floors) != len(self.cross):
            raise ValueError(
                f"{self.label}: {len(self.cross_floors)} cross floors for {len(self.cross)} "
                "cross signals"
            )

    @property
    def floors(self) -> tuple[float, ...]:
        """Each cross signal's floor, -inf where it has none (a file without floors: none)."""
        return self.cross_floors or (-math.inf,) * len(self.cross_signals)

    def cross_values(self, signals: Mapping[str, float]) -> tuple[float, ...]:
        """The cross signals' values as the relation reads them (each at least its floor; an
        absent one NaN)."""
        values = [float(signals.get(n, math.nan)) for n in self.cross_signals]
        if not self.cross_floors:
            return tuple(values)
        floors = zip(values, self.cross_floors, strict=True)
        return tuple(v if v != v else max(v, f) for v, f in floors)

    def reference(self, second: float, others: tuple[float, ...]) -> float:
        """The first unit's value as the second tells it: scale, cross-axis terms, offset."""
        if len(others) != len(self.cross):
            raise ValueError(f"{self.label}: {len(others)} cross values for {len(self.cross)}")
        coupled = sum(map(mul, self.cross, others))
        return self.scale * second + coupled + self.offset

    @property
    def label(self) -> str:
        return f"{self.quantity}: {self.first} / {self.second}"

    @property
    def test(self) -> str:
        """The name of the pair's test in a finding's detail (a frozen unit's is "stuck")."""
        return "noise" if self.roughness else "drift" if self.drift > 0 else "step"


@dataclass(frozen=True)
class RedundancyModel:
    dt: float
    pairs: tuple[RedundantPair, ...]
    rate_per_hour: float = 0.01  # stated false alarms per flight hour of all pairs together
    baseline_s: float = 30.0  # time constant of each pair's baseline
    coupling_s: float = 600.0  # time over which a pair's coupling may drift by its coupling_sd
    startup_steps: int = 100  # steps from a pair's first sample to its test's arming
    min_startup_samples: int = 10  # and at least this many samples of it by then
    clear_steps: int = 25  # steps of agreement before a named unit is cleared
    isolation_steps: int = 15  # steps after the onset over which the gyro unit is named
    missing: tuple[str, ...] = ()  # redundancies the logs did not hold ("no second IMU")
    disagreements: tuple[str, ...] = ()  # pairs that disagreed from the start, with size
    signals: dict[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def output_signals(self) -> tuple[str, ...]:
        """The servo outputs the pairs' relations read (``output_signal`` names), once each:
        what the monitor adds to the units' signals at each step."""
        names = (n for pair in self.pairs for n in pair.cross_signals)
        return tuple(dict.fromkeys(n for n in names if output_channel(n) is not None))


def threshold_for_rate(rate_per_hour: float, dt: float, tests: int, windows: int) -> float:
    """Threshold on ``max_k z_k**2`` for a false-alarm rate per flight hour.

    Each step each test compares ``windows`` Gaussian z (two-sided); counting every step as
    a fresh chance (conservative: overlapping windows are correlated) gives a per-step tail
    probability ``rate * dt / (3600 * tests * windows)``.
    """
    if not (rate_per_hour > 0 and dt > 0 and tests > 0 and windows > 0):
        raise ValueError(
            f"threshold_for_rate needs positive rate, dt, tests and windows, got "
            f"{rate_per_hour!r}, {dt!r}, {tests!r}, {windows!r}"
        )
    p = rate_per_hour * dt / (3600.0 * tests * windows)
    return float(norm.isf(p / 2.0) ** 2)


# ----------------------------------------------------------------------------- the detector
@dataclass(frozen=True)
class RedundancyFinding:
    """A unit named at fault (or cleared): ``name`` is the owner's term ("gyro q, IMU 2")."""

    kind: str  # "detected", "isolated", "cleared" or "withdrawn" (passed before it was named)
    quantity: str
    unit: str
    statistic: float
    threshold: float
    test: str  # "step", "drift", "stuck" or "noise"
    pair: str
    named_by: str = ""  # what chose the unit between two gyros (an "isolated" finding's)

    @property
    def name(self) -> str:
        return sensor_name(self.quantity, self.unit)


def sensor_name(quantity: str, unit: str) -> str:
    """The owner's name of a sensor: "gyro q, IMU 2", "airspeed (pitot)", "baro altitude"."""
    if quantity.startswith("gyro"):
        return f"{quantity}, {unit}"
    if quantity == "airspeed":
        return "airspeed (pitot)"
    if quantity in ATTITUDE_ANGLES:
        return f"{quantity} ({unit})"
    return quantity


def _sampled(pair: RedundantPair, fresh: Mapping[str, Any], signals: Mapping[str, Any]) -> Any:
    """Whether this step holds a new sample of the pair's difference: the units' own messages
    arrived in it, and two IMUs' samples carry the same autopilot time stamp (the grid's step
    may hold one IMU's sample of one instant and the other's of the next). One step's flags and
    floats give a bool; arrays of flags and stamps give one per step."""
    return _sampled_by(sampling_plan(pair), fresh, signals)


def sampling_plan(pair: RedundantPair) -> tuple[str, str, str, str | None, str | None]:
    """What :func:`_sampled` reads of a pair: its units' fresh flags, its ``sample_on`` and
    (two IMUs sampled together) their time stamps' signals."""
    stamps = (None, None)
    if pair.sample_on == "both":
        stamps = stamp_signal(pair.first_signal), stamp_signal(pair.second_signal)
        if None in stamps:
            stamps = (None, None)
    first = _FRESH_OF.get(pair.first_signal, pair.first_signal)
    second = _FRESH_OF.get(pair.second_signal, pair.second_signal)
    return first, second, pair.sample_on, *stamps


def _sampled_by(
    plan: tuple[str, str, str, str | None, str | None],
    fresh: Mapping[str, Any],
    signals: Mapping[str, Any],
) -> Any:
    first_name, second_name, sample_on, first_stamp, second_stamp = plan
    if sample_on == "first":
        return _flag(fresh.get(first_name, False))
    if sample_on == "second":
        return _flag(fresh.get(second_name, False))
    if sample_on != "both":
        return True
    sampled = _flag(fresh.get(first_name, False)) & _flag(fresh.get(second_name, False))
    if first_stamp is not None:
        gap = abs(signals.get(first_stamp, math.nan) - signals.get(second_stamp, math.nan))
        sampled = sampled & (gap <= STAMP_TOLERANCE_MS)  # False also when a stamp is absent
    return sampled


def _flag(value: Any) -> Any:
    """A fresh flag as a bool (arrays of flags as they are)."""
    return value if isinstance(value, np.ndarray) else bool(value)


#: The grid signals a derived measurement's freshness is told by.
_FRESH_OF = {"pitot_pressure_airspeed": "pitot_diff_pa", "triangle_airspeed": "gps_vn",
             "baro_altitude": "baro_pa"}  # fmt: skip


def _fresh(name: str, fresh: Mapping[str, bool]) -> bool:
    return bool(fresh.get(_FRESH_OF.get(name, name), False))


def _measure(name: str, signals: Mapping[str, float], measured: dict[str, float]) -> float:
    """:func:`scalar_measurement`, once a step: ``measured`` holds the step's (several pairs
    share a unit, the airspeed triangle three)."""
    value = measured.get(name)
    if value is None:
        value = measured[name] = scalar_measurement(name, signals)
    return value


def _roughness(values: Sequence[float]) -> float:
    """The mean square change from one reading to the next (0 with fewer than 3 readings)."""
    if len(values) < 3:
        return 0.0
    return sum((b - a) ** 2 for a, b in pairwise(values)) / (len(values) - 1)


def _clipped_square(delta: float, var: float) -> float:
    """``delta**2``, at most VARIANCE_CLIP**2 running variances."""
    return min(delta * delta, VARIANCE_CLIP * VARIANCE_CLIP * var)


def low_pass(previous: float, value: float, gain: float) -> float:
    """One step of a first-order low-pass: ``previous + gain (value - previous)``, started at
    the first value (``previous`` NaN); an absent value (NaN) leaves it at ``previous``."""
    if value != value or previous != previous:
        return previous if value != value else value
    return previous + gain * (value - previous)


def low_passed(values: np.ndarray, gain: float) -> np.ndarray:
    """A series through :func:`low_pass`, step by step, as a pair's detector filters it."""
    out = np.empty(len(values))
    previous = math.nan
    for k, value in enumerate(np.asarray(values, dtype=float).tolist()):
        previous = low_pass(previous, value, gain)
        out[k] = previous if value == value else math.nan
    return out


def _coupling(state: _PairState, size: int) -> list[float]:
    """This flight's coupling correction of a pair (zeros before any is estimated)."""
    return list(state.coupling) if state.coupling is not None else [0.0] * size


def _clear_spread(ratio: float, state: _PairState, floor: float) -> float:
    """The spread, in running sigmas, of a clearing window's departure from the relation held
    since the onset: the window mean's own (``ratio``) and, for a coupled pair, that of the
    held baseline and coupling at this sample's rates, ``h' P h`` with ``h = (1, rates)``. The
    coupling is learnt mostly in straight flight, so in a turn it is the less certain, and the
    units' difference stands off the held relation by as much with neither unit at fault (on
    ALFA about one sigma at 0.3 rad/s)."""
    if state.cov is None or not state.regressors:
        return ratio
    h = (1.0, *state.regressors)
    held = _quadratic(state.cov, h)
    return math.sqrt(ratio * ratio + max(held, 0.0) / max(state.var, floor))


def _quadratic(matrix: list[list[float]], vector: tuple[float, ...]) -> float:
    """``v' M v`` of a coupled pair's covariance (or a block of it) and a rate vector."""
    return sum(map(mul, vector, _times(matrix, vector)))


def _times(matrix: list[list[float]], vector: tuple[float, ...]) -> list[float]:
    """A coupled pair's covariance (plain floats: a 3-4 state filter is quicker without
    numpy) times a vector."""
    return [sum(map(mul, row, vector)) for row in matrix]


def _correction(state: _PairState) -> float:
    """This sample's part of the difference the flight's coupling explains."""
    if state.coupling is None or not state.regressors:
        return 0.0
    return sum(map(mul, state.coupling, state.regressors))  # of one length: delta over w


def _steady_drift(pair: RedundantPair) -> bool:
    """A drift pair whose difference has no gusts in it (the baro's against the GPS altitude):
    its spread follows the difference as a step pair's does, clipped, and only while its CUSUM
    holds nothing. The pitot's against the triangle reads every gust the triangle's slow wind
    misses, and its spread must widen with a rough patch as fast as the patch comes."""
    return pair.drift > 0 and pair.quantity == BARO_QUANTITY


def quiet_sample(pair: RedundantPair, statistic: float) -> bool:
    """Whether a sample may move the baseline and the spread: under the quiet limit, and a
    steady drift pair's only while its CUSUM holds nothing (a sample past the allowance is
    evidence of a drift, and a spread it widened would whiten the rest of the drift away).
    Without a quiet limit (the fit's first run) every sample does, whatever the sums."""
    if _steady_drift(pair) and math.isfinite(pair.quiet_limit):
        return statistic <= 0.0
    return statistic < pair.quiet_limit


def _cusum_step(pair: RedundantPair, state: _PairState) -> float:
    """One sample of a drift pair's two-sided CUSUM; returns its statistic, the larger sum.

    A slow drift (a baro drifting 0.5 m/s) departs from the baseline less than the nominal
    wander does in any one window for several seconds, but keeps departing on one side. Page's
    cumulative sum of the first window's whitened departure ``z`` less an allowance ``drift``,
    ``g = max(0, g + z - drift)`` (and its mirror), stays at 0 while the departures are
    nominal and grows with the square of the time since a ramp began. Its threshold comes
    from its nominal block maxima for the stated rate like the step statistic's (with too few
    positive blocks for a tail, the floor: see identification.redundancy)."""
    z = state.departures[0] / pair.window_ratio[0] if state.departures else math.nan
    if z != z:
        return max(state.cusum)
    up, down = state.cusum
    state.cusum = (max(0.0, up + z - pair.drift), max(0.0, down - z - pair.drift))
    return max(state.cusum)


ROUGHNESS_GAP_STEPS = 10  # two samples further apart than this are not consecutive
# A roughness pair whose mean square change while starting is over this many of its nominal
# spreads is rough from the start (noise the baseline would take in): reported, not tested.
ROUGH_START = 6.0
# A roughness value is capped at this many nominal spreads: noise raises every sample's, while
# one nominal transient (ALFA 07-18 16-22 at 30 s: the pitot jumping back 5.9 m/s in one sample
# from a fall while the triangle rose) raised one sample's by over 90 spreads of the other
# flights and alone crossed the threshold with the spread held at the nominal one (closest
# approach of that flight held out 1.33 uncapped, 0.39 at 30, 0.34 at 20; a 2 m/s noise found
# within 5 s in 11, 10 and 12 of 15 cases).
ROUGHNESS_CAP = 30.0


# A change across a lost sample spans two of the unit's intervals, and a nominal transient seen in
# one change instead of two looks rougher: on ALFA 07-18-16-22 at 30 s, with 10 % of the frames
# dropped, the pitot's 10.1 -> 19.9 m/s in one 0.8 s change crossed the threshold the 10.1 ->
# 14.0 -> 19.9 of the whole log stays under. A gap over ROUGHNESS_LOST of the unit's usual
# interval (and a step more, for a unit sampled every step or two) is such a change: no value.
ROUGHNESS_LOST = 1.5
INTERVAL_GAIN = 0.05  # of a gap, to the running usual interval of the unit's samples


def roughness(state: _PairState, d: float, step: int, cap: float = math.inf) -> float:
    """A roughness pair's value of this sample: the square of the difference's change since
    the previous sample, at most ``cap``; NaN for the first sample after a gap (an absent
    difference, more than ROUGHNESS_GAP_STEPS steps since the last one, or a lost sample
    between them: see ROUGHNESS_LOST). The difference's offset cancels; its scale and lag are
    the step pair's, so the reference's own change is taken out."""
    previous, at = state.previous, state.previous_step
    state.previous, state.previous_step = d, step
    gap = step - at
    if d != d or previous != previous or gap > ROUGHNESS_GAP_STEPS:
        return math.nan
    usual = state.interval
    state.interval = gap if usual != usual else usual + INTERVAL_GAIN * (gap - usual)
    if gap > max(ROUGHNESS_LOST * usual, usual + 1.0):  # False while usual is NaN
        return math.nan
    return min((d - previous) ** 2, cap)


def _largest_z2(
    pair: RedundantPair,
    departures: tuple[float, ...],
    held: float = 0.0,
    longest: float = math.inf,
) -> float:
    """The step statistic: the largest ``z**2 / (r**2 + held)`` of the complete windows of at
    most ``longest`` samples (0 without one), ``held`` a coupled pair's :func:`_coupling_spread`
    (0: ``(z / r)**2``). A roughness pair counts its upward departures only: a smoother
    difference is no noise (a frozen unit is the stuck test's)."""
    z2 = 0.0
    for z, r, k in zip(departures, pair.window_ratio, pair.windows, strict=False):
        if z != z or k > longest or (pair.roughness and z < 0.0):
            continue
        value = z * z / (r * r + held) if held else (z / r) ** 2
        if value > z2:
            z2 = value
    return z2


def _coupling_spread(state: _PairState, floor: float) -> float:
    """A coupled pair's departure spread from its coupling's own uncertainty at this sample's
    rates, ``c' P c`` over the running variance (``c``: the rates, ``P``: the coupling's block of
    the pair's covariance; 0 for a pair without coupling). The coupling is learnt mostly in
    straight flight, so a sustained turn's rates carry its error into every sample of a window
    alike: on ALFA, identified on 9 flights, a 3-s turn at 0.3 rad/s stood a gyro r pair's
    30-sample window 0.84 sigma off (z**2 53, threshold 43) with neither unit at fault."""
    if state.cov is None or not state.regressors:
        return 0.0
    rates = state.regressors
    block = [row[1:] for row in state.cov[1:]]
    spread = _quadratic(block, rates)
    return max(spread, 0.0) / max(state.var, floor)


@dataclass
class _PairState:
    baseline: float = math.nan
    var: float = math.nan  # running variance of the difference about the baseline
    valid: int = 0
    first_step: int = -1  # step of the pair's first sample
    armed: bool = False
    history: list[float] = field(default_factory=list)  # recent differences (NaN = absent)
    peak: float = 0.0  # this step's max z**2
    alarm: bool = False
    onset: int = -1  # step the alarm began
    agree: int = -1  # step since which the alarmed difference is back at its baseline
    spell: list[tuple[int, bool]] = field(default_factory=list)  # its samples: (step, out)
    last_sample: int = -1  # step of the pair's latest sample
    repeat: int = 0  # steps the first unit has repeated one fresh value
    last: float = math.nan
    off: str = ""  # why the pair does not test (a disagreement at the start)
    # the second unit's recent values: its own and its cross signals' (``lag`` + 1 of them)
    seconds: deque[tuple[float, tuple[float, ...]]] = field(default_factory=deque)
    departures: tuple[float, ...] = ()  # this step's per-window departures (over sigma)
    held: float = 0.0  # and their spread from the coupling's uncertainty (_coupling_spread)
    regressors: tuple[float, ...] = ()  # this sample's reference rate vector (coupled pairs)
    coupling: list[float] | None = None  # this flight's coupling correction delta
    cov: list[list[float]] | None = None  # covariance of (baseline, delta)
    cusum: tuple[float, float] = (0.0, 0.0)  # a drift pair's upward and downward sums
    previous: float = math.nan  # a roughness pair's previous difference
    previous_step: int = -1  # and the step it was sampled in
    interval: float = math.nan  # and the usual steps between its samples (running)
    level: tuple[float, int] = (0.0, 0)  # a roughness pair's mean difference while starting
    smoothed: float = math.nan  # the second unit's low-passed reading (a pair with smoothing)


@dataclass(frozen=True)
class _PairConstants:
    """What one pair's step uses that stays the same over the flight: its sampling rule
    (:func:`sampling_plan`) and the variances its filters add or floor at, computed once."""

    plan: tuple[str, str, str, str | None, str | None]
    sigma2: float  # sigma**2, the nominal one-sample variance
    floor: float  # (SIGMA_FLOOR * sigma)**2, the least running variance
    ceiling: float  # (DRIFT_SPREAD_CAP * sigma)**2 for a drift pair, the most; else inf
    baseline_walk: float  # BASELINE_WALK * alpha**2, times r: the baseline's walk per sample
    coupling_walk: float  # coupling_sd**2 * dt / coupling_s: each coupling's walk per sample

    @classmethod
    def of(cls, pair: RedundantPair, model: RedundancyModel) -> _PairConstants:
        alpha = model.dt / model.baseline_s
        return cls(
            sampling_plan(pair),
            pair.sigma**2,
            (SIGMA_FLOOR * pair.sigma) ** 2,
            (DRIFT_SPREAD_CAP * pair.sigma) ** 2 if pair.drift > 0 else math.inf,
            BASELINE_WALK * alpha**2,
            pair.coupling_sd**2 * model.dt / model.coupling_s,
        )


@dataclass
class _Fault:
    quantity: str
    unit: str | None  # None while not yet named
    pair: int
    onset: int
    statistic: float
    threshold: float
    test: str


class RedundancyDetector:
    """Per step: the pairs' tests, the unit named, and its clearing (pure, no I/O)."""

    def __init__(self, model: RedundancyModel) -> None:
        self.model = model
        self._state = [_PairState(seconds=deque(maxlen=p.lag + 1)) for p in model.pairs]
        self._constants = [_PairConstants.of(pair, model) for pair in model.pairs]
        self._history = max((max(p.windows) for p in model.pairs), default=1) + max(
            (p.lag for p in model.pairs), default=0
        )
        self._step = 0
        self._faults: dict[str, _Fault] = {}  # quantity -> its open fault
        self._attitude: deque[tuple[int, np.ndarray]] = deque()  # (step, roll pitch yaw) fresh
        self._rates: dict[str, deque[tuple[float, ...]]] = {}  # unit -> Euler rates per step
        self.problems: list[str] = []
        self._alpha = model.dt / model.baseline_s
        self._imus = tuple(  # the IMUs of the gyro pairs, whose kinematics name a unit
            u for u in GYRO_UNITS
            if any(p.quantity.startswith("gyro") and u in (p.first, p.second)
                   for p in model.pairs)
        )  # fmt: skip
        self._gyro_signals = {u: tuple(imu_signal(u, a) for a in GYRO_AXES) for u in self._imus}
        # steps of attitude and Euler rates kept for naming a gyro unit
        self._keep = KINEMATIC_PRE_STEPS + 2 * model.isolation_steps + self._history
        names = [name for axes in self._gyro_signals.values() for name in axes]
        # gyro signal -> its fresh readings (step, value), for a unit that gives itself away
        self._readings: dict[str, deque[tuple[int, float]]] = {
            name: deque(maxlen=self._keep + OWN_GAP_STEPS) for name in names
        }

    # ------------------------------------------------------------------ public
    @property
    def faulty(self) -> dict[str, str]:
        """Quantity -> unit named at fault and not yet cleared."""
        return {q: f.unit for q, f in self._faults.items() if f.unit is not None}

    def step(
        self, signals: Mapping[str, float], fresh: Mapping[str, bool]
    ) -> list[RedundancyFinding]:
        """One grid step; returns what changed (a detection, a unit named, a clearing)."""
        out: list[RedundancyFinding] = []
        self._kinematics(signals, fresh)
        measured: dict[str, float] = {}  # this step's measurements, each computed once
        for index, pair in enumerate(self.model.pairs):
            out += self._pair_step(index, pair, signals, fresh, measured)
        out += self._isolate()
        self._step += 1
        return out

    def peak_ratio(self) -> float:
        """The largest statistic over its threshold this step (1 would be an alarm)."""
        ratios = [s.peak / p.threshold for s, p in zip(self._state, self.model.pairs, strict=True)]
        return max(ratios, default=0.0)

    def peaks(self) -> list[float]:
        """Each pair's statistic this step (its largest z**2; 0 without a sample)."""
        return [s.peak for s in self._state]

    def departures(self) -> list[tuple[float, ...]]:
        """Each pair's departures this step, one per window over sigma (none without a sample)."""
        return [s.departures for s in self._state]

    def held(self) -> list[float]:
        """Each pair's spread of those departures from its coupling (0 without one)."""
        return [s.held for s in self._state]

    def covered(self) -> set[str]:
        """Quantities with a pair that tests (armed, and not off since the start)."""
        return {
            p.quantity for s, p in zip(self._state, self.model.pairs, strict=True)
            if s.armed and not s.off
        }  # fmt: skip

    def substitute(
        self, quantity: str, unit: str, signals: Mapping[str, float], fresh: Mapping[str, bool]
    ) -> tuple[float, bool, float]:
        """The named unit's value as a healthy partner tells it: the partner carried through
        the pair's scale, offset and this flight's baseline, with the variance that adds to
        the named unit's own noise (the pair's spread about its baseline, in the named unit's
        terms). (NaN, False, 0) without a partner (the pitot's own pressure is not one: it is
        the same pitot). The pressure named is that pitot named: the value given is then the
        pitot's airspeed, the one reading of it the command path takes."""
        if unit == PITOT_PRESSURE:
            unit = PITOT
        for index, (pair, state) in enumerate(zip(self.model.pairs, self._state, strict=True)):
            if pair.quantity != quantity or not state.armed or state.off:
                continue
            if unit not in (pair.first, pair.second) or PITOT_PRESSURE in (pair.first, pair.second):
                continue
            if pair.roughness:  # its baseline is of the difference's change, not of its value
                continue
            partner = pair.second if unit == pair.first else pair.first
            partner_signal = pair.second_signal if unit == pair.first else pair.first_signal
            value = scalar_measurement(partner_signal, signals)
            others = pair.cross_values(signals)
            delta = _coupling(state, len(others) + 1)
            spread = max(state.var, self._constants[index].floor)
            if unit == pair.first:
                coupled = sum(c * x for c, x in zip(delta, (value, *others), strict=True))
                value = pair.reference(value, others) + state.baseline + coupled
            else:  # the cross terms are the named unit's other axes: healthy or not, small
                coupled = pair.reference(0.0, others) - pair.offset
                coupled += sum(c * x for c, x in zip(delta[1:], others, strict=True))
                value = (value - pair.offset - state.baseline - coupled) / (pair.scale + delta[0])
                spread /= (pair.scale + delta[0]) ** 2
            if partner != self.faulty.get(quantity) and math.isfinite(value):
                return value, _fresh(partner_signal, fresh), spread
        return math.nan, False, 0.0

    # ------------------------------------------------------------------ one pair
    def _pair_step(
        self,
        index: int,
        pair: RedundantPair,
        signals: Mapping[str, float],
        fresh: Mapping[str, bool],
        measured: dict[str, float],
    ) -> list[RedundancyFinding]:
        state = self._state[index]
        if state.off:  # disagreed from the start: it does not test, and never will this flight
            state.peak = 0.0
            return []
        constants = self._constants[index]
        sampled = _sampled_by(constants.plan, fresh, signals)
        d = self._difference(pair, signals, state, sampled, measured)
        state.peak = 0.0
        if not sampled:
            return []  # no new sample of the difference in this step
        state.departures = ()
        if pair.roughness:
            if not state.armed and d == d:
                mean, n = state.level
                state.level = (mean + (d - mean) / (n + 1), n + 1)
            d = roughness(state, d, self._step, ROUGHNESS_CAP * pair.sigma)
        if math.isnan(d):
            return []  # a unit that is absent is a dropout of that unit, not a fault
        state.history.append(d - _correction(state))
        state.last_sample = self._step
        if len(state.history) > self._history + 1:
            state.history.pop(0)
        state.valid += 1
        if state.first_step < 0:
            state.first_step = self._step
        if not state.armed:
            self._start(pair, state, d, constants)
            return []
        state.departures = self._departures(state, pair.windows, constants.floor)
        state.held = _coupling_spread(state, constants.floor)
        z2 = _largest_z2(pair, state.departures, state.held)
        if pair.drift > 0:
            z2 = _cusum_step(pair, state)
        state.peak = z2
        stuck = self._stuck(pair, state, signals, fresh, measured)
        if not state.alarm:
            if quiet_sample(pair, z2):  # the baseline follows only a quiet difference
                self._follow(pair, state, d, constants)
            if stuck:  # said in the stuck test's own terms: the repeats against those it takes
                repeats, needed = float(state.repeat), float(pair.frozen_samples)
                return self._onset(index, pair, state, repeats, needed, "stuck")
            if z2 > pair.threshold:
                return self._onset(index, pair, state, z2, pair.threshold, pair.test)
            return []
        return self._maybe_clear(index, pair, state, stuck)

    def _difference(
        self,
        pair: RedundantPair,
        signals: Mapping[str, float],
        state: _PairState,
        sampled: bool,
        measured: dict[str, float],
    ) -> float:
        """The difference of a new sample (NaN without one). The second's values are kept every
        step for the lag (``lag`` steps back), and low-passed every step for a pair with
        smoothing; otherwise only a sampled step's is read. ``measured``: the step's
        measurements so far (by name), which this one adds to."""
        smoothing = pair.smoothing < 1.0
        if pair.lag or sampled or smoothing:
            second = _measure(pair.second_signal, signals, measured)
            if smoothing:  # an absent reading leaves the filter where it was, and is absent
                state.smoothed = low_pass(state.smoothed, second, pair.smoothing)
                second = state.smoothed if second == second else math.nan
            others = pair.cross_values(signals) if pair.cross_signals else ()
            state.seconds.append((second, others))  # holds the last lag + 1
        if not sampled or len(state.seconds) <= pair.lag:
            return math.nan
        second, others = state.seconds[0]
        if not second > pair.min_second:
            return math.nan
        state.regressors = (second, *others) if pair.coupling_sd > 0 else ()
        return _measure(pair.first_signal, signals, measured) - pair.reference(second, others)

    def _start(
        self, pair: RedundantPair, state: _PairState, d: float, constants: _PairConstants
    ) -> None:
        """The first steps: the baseline is their mean; a baseline already far from the fitted
        offset is a disagreement from the start (reported, and the pair does not test). A
        roughness pair tells it by its difference's mean (the step pair's verdict), and is off
        too when its own baseline is already ROUGH_START spreads up (a unit noisy from the
        start)."""
        n = state.valid
        if state.regressors:
            self._estimate(pair, state, d, constants, startup=True)
        elif n == 1:
            state.baseline, state.var = d, 0.0
        else:
            delta = d - state.baseline
            state.baseline += delta / n
            state.var += (delta * (d - state.baseline) - state.var) / n
        started = self._step - state.first_step >= self.model.startup_steps
        state.armed = started and n >= self.model.min_startup_samples
        if pair.roughness:  # whitened by the nominal spread (see _follow)
            state.var = constants.sigma2
        if not state.armed:
            return
        level = state.level[0] if pair.roughness else state.baseline
        if abs(level) > pair.start_limit:
            state.off = (
                f"{pair.quantity}: {pair.first} against {pair.second}: the units "
                f"disagree from the start by {level:+.3g} (allowed "
                f"{pair.start_limit:.3g}); not tested"
            )
            if not pair.roughness:  # a roughness pair's is said by the step pair of its units
                self._problem(state.off)
        elif pair.roughness and state.baseline > ROUGH_START * pair.sigma:
            state.off = (
                f"{pair.quantity}: {pair.first} against {pair.second}: the difference is "
                f"rough from the start (mean square change {state.baseline:.3g}, allowed "
                f"{ROUGH_START * pair.sigma:.3g}); not tested for noise"
            )
            self._problem(state.off)

    def _problem(self, line: str) -> None:
        """A problem said once: a drift pair of the same units as a step pair disagrees from
        the start by the same amount, in the same words."""
        if line not in self.problems:
            self.problems.append(line)

    def _follow(
        self, pair: RedundantPair, state: _PairState, d: float, constants: _PairConstants
    ) -> None:
        """The baseline and the spread follow a quiet difference slowly (time constant
        ``baseline_s``); the spread never falls under SIGMA_FLOOR of the nominal sigma. A
        roughness pair's spread stays the nominal one: its values are squares, whose own squares
        grow with the noise's fourth power, so the first noisy samples, still under the
        threshold, would widen it and hide the noise they begin."""
        if state.regressors:
            self._estimate(pair, state, d, constants, startup=False)
            return
        delta = d - state.baseline
        state.baseline += self._alpha * delta
        if pair.roughness:
            return
        unclipped = pair.drift > 0 and not _steady_drift(pair)
        square = delta * delta if unclipped else _clipped_square(delta, state.var)
        state.var += self._alpha * (square - state.var)
        state.var = min(max(state.var, constants.floor), constants.ceiling)

    def _estimate(
        self,
        pair: RedundantPair,
        state: _PairState,
        d: float,
        constants: _PairConstants,
        startup: bool,
    ) -> None:
        """One Kalman step of (baseline, coupling) on a quiet sample of a coupled pair.

        The state random-walks: the baseline by BASELINE_WALK times the variance that alone
        would give it the steady gain ``alpha`` of ``baseline_s``, the coupling by
        ``coupling_sd`` over ``coupling_s``. While starting, the baseline has no prior (its first
        sample sets it) and the running variance is the mean square innovation."""
        h = (1.0, *state.regressors)
        size = len(h)
        r = max(state.var, constants.sigma2) if state.valid > 1 else constants.sigma2
        if state.cov is None:
            state.coupling = [0.0] * (size - 1)
            prior = [1e6 * constants.sigma2] + [pair.coupling_sd**2] * (size - 1)
            state.cov = [[prior[i] if i == j else 0.0 for j in range(size)] for i in range(size)]
            state.baseline = 0.0
        cov = state.cov  # plain floats: a 3-4 state filter is quicker without numpy
        cov[0][0] += constants.baseline_walk * r
        for i in range(1, size):
            cov[i][i] += constants.coupling_walk
        theta = [state.baseline, *state.coupling]
        innovation = d - sum(map(mul, h, theta))
        ph = _times(cov, h)
        total = sum(map(mul, h, ph)) + r
        gain = [v / total for v in ph]
        theta = [t + g * innovation for t, g in zip(theta, gain, strict=True)]
        state.cov = [[c - g * v for c, v in zip(row, ph, strict=True)]
                     for row, g in zip(cov, gain, strict=True)]  # fmt: skip
        state.baseline, state.coupling = theta[0], theta[1:]
        n = state.valid
        if startup:  # the mean square innovation (none yet at the first sample)
            state.var = 0.0 if n == 1 else state.var + (innovation**2 - state.var) / n
        else:
            state.var += self._alpha * (_clipped_square(innovation, state.var) - state.var)
            state.var = max(state.var, constants.floor)

    @staticmethod
    def _departures(state: _PairState, windows: tuple[int, ...], floor: float) -> tuple[float, ...]:
        """Each window's mean departure from the baseline over the running sigma, floored at
        ``floor`` in variance (NaN where the window is not complete). The history holds valid
        samples only."""
        history = state.history
        sigma = math.sqrt(max(state.var, floor))
        size, baseline = len(history), state.baseline
        return tuple(
            [(sum(history[-k:]) / k - baseline) / sigma if size >= k else math.nan for k in windows]
        )

    def _stuck(
        self,
        pair: RedundantPair,
        state: _PairState,
        signals: Mapping[str, float],
        fresh: Mapping[str, bool],
        measured: dict[str, float],
    ) -> bool:
        """Whether the first unit has repeated one value for ``frozen_samples`` of its fresh
        samples at the pair's samples: a unit read as it comes or derived (the baro's
        altitude from its pressure, the pitot's airspeed from its own), told fresh by its source."""
        if pair.frozen_samples <= 0 or not _fresh(pair.first_signal, fresh):
            return False
        value = _measure(pair.first_signal, signals, measured)
        state.repeat = state.repeat + 1 if value == state.last else 0
        state.last = value
        return state.repeat >= pair.frozen_samples

    def _onset(
        self,
        index: int,
        pair: RedundantPair,
        state: _PairState,
        statistic: float,
        threshold: float,
        test: str,
    ) -> list[RedundancyFinding]:
        """A pair's alarm: its quantity's fault opened (unless another pair's is open), named
        at once where the pair tests one unit; ``statistic`` and ``threshold`` are the test's
        that alarmed (for the stuck test, the first unit's repeats and the repeats it takes)."""
        state.alarm, state.onset, state.agree, state.spell = True, self._step, -1, []
        if pair.quantity in self._faults:
            return []  # the quantity's fault is already open (another pair saw it first)
        unit = pair.first if pair.single else None
        self._faults[pair.quantity] = _Fault(
            pair.quantity, unit, index, self._step, statistic, threshold, test
        )
        found = [
            RedundancyFinding(
                "detected", pair.quantity, unit or "", statistic, threshold, test, pair.label
            )
        ]
        if unit is not None:
            found.append(
                RedundancyFinding(
                    "isolated", pair.quantity, unit, statistic, threshold, test, pair.label
                )
            )
        return found

    def _maybe_clear(
        self, index: int, pair: RedundantPair, state: _PairState, stuck: bool
    ) -> list[RedundancyFinding]:
        """Back within three spreads of the pre-fault baseline in the clearing window (the
        first of at least ``CLEAR_WINDOW`` samples) for ``clear_steps`` steps, but for a stray
        sample (:meth:`_quiet`; the spread of the window's mean and of the relation held since
        the onset: :func:`_clear_spread`). The quantity's fault clears when no other pair of
        it that still samples is alarmed."""
        j = next((i for i, k in enumerate(pair.windows) if k >= CLEAR_WINDOW), -1)
        z = state.departures[j] if state.departures else math.nan
        band = 3.0 * _clear_spread(pair.window_ratio[j], state, self._constants[index].floor)
        if not self._quiet(state, abs(z) < band, stuck):
            return []
        state.alarm, state.agree, state.spell, state.cusum = False, -1, [], (0.0, 0.0)
        fault = self._faults.get(pair.quantity)
        if fault is None:
            return []
        recent = self._step - self.model.clear_steps
        for other, p in zip(self._state, self.model.pairs, strict=True):
            if other is not state and p.quantity == pair.quantity and other.alarm:
                if other.last_sample >= recent:
                    return []
                other.alarm = False  # an alarmed pair that no longer samples does not hold it
        del self._faults[pair.quantity]
        self._let_go(pair.quantity)  # the samples of the fault, still in the longer windows
        if fault.unit is None:  # back in agreement before a unit was named
            return [
                RedundancyFinding(
                    "withdrawn", pair.quantity, "", state.peak, pair.threshold, fault.test,
                    pair.label,
                )
            ]  # fmt: skip
        return [
            RedundancyFinding(
                "cleared", pair.quantity, fault.unit, state.peak, pair.threshold, fault.test,
                pair.label,
            )
        ]  # fmt: skip

    def _quiet(self, state: _PairState, inside: bool, stuck: bool) -> bool:
        """Whether an alarmed pair has been quiet for ``clear_steps`` steps, this sample inside
        the band: a spell whose samples over its last ``clear_steps`` steps are out of the
        band in at most one of every CLEAR_EXIT_EVERY (a frozen unit ends it at once)."""
        step = self._step
        if stuck or (not inside and state.agree < 0):
            state.agree, state.spell = -1, []
            return False
        if state.agree < 0:
            state.agree = step  # quiet since this step
        since = step - self.model.clear_steps
        state.spell = [(s, out) for s, out in state.spell if s > since]
        state.spell.append((step, not inside))
        if sum(out for _, out in state.spell) > len(state.spell) // CLEAR_EXIT_EVERY:
            state.agree, state.spell = -1, []
            return False
        return inside and step - state.agree >= self.model.clear_steps

    # ------------------------------------------------------------------ naming a gyro unit
    def _kinematics(self, signals: Mapping[str, float], fresh: Mapping[str, bool]) -> None:
        """Keep each tested IMU's Euler rates per step and the fresh attitude samples."""
        roll = signals.get("att_roll", math.nan)
        pitch = signals.get("att_pitch", math.nan)
        keep = self._keep
        sr, cr, cp = math.sin(roll), math.cos(roll), math.cos(pitch)
        cp = math.copysign(max(abs(cp), 0.1), cp) if cp == cp else cp
        tp = math.sin(pitch) / cp
        for unit, names in self._gyro_signals.items():
            p, q, r = readings = [signals.get(name, math.nan) for name in names]
            for name, value in zip(names, readings, strict=True):
                if fresh.get(name, False) and math.isfinite(value):
                    self._readings[name].append((self._step, value))
            turn = q * sr + r * cr
            series = self._rates.get(unit)
            if series is None:
                series = self._rates[unit] = deque(maxlen=keep)
            series.append((p + turn * tp, q * cr - r * sr, turn / cp))
        if fresh.get("att_roll", False) and math.isfinite(roll):
            angles = np.array([roll, pitch, signals.get("att_yaw", math.nan)], dtype=float)
            self._attitude.append((self._step, angles))
            while self._attitude[0][0] <= self._step - keep:
                self._attitude.popleft()

    def _isolate(self) -> list[RedundancyFinding]:
        """Name the unit of each open fault ``isolation_steps`` after its onset, if the
        disagreement still stands then (over the threshold, or the unit still frozen) or a unit
        gives itself away by its readings (a noisy unit's disagreement comes and goes); one
        that has passed (a manoeuvre beyond what the nominal flights held: a rudder hard over
        after a failure) is withdrawn and its pairs test again on new samples."""
        out = []
        for quantity, fault in list(self._faults.items()):
            if fault.unit is not None or self._step - fault.onset < self.model.isolation_steps:
                continue
            pair = self.model.pairs[fault.pair]
            own = self._own_choice(pair, fault.onset)
            standing = self._standing(pair, self._state[fault.pair], self._step - fault.onset)
            if own is None and not standing:
                del self._faults[quantity]
                self._let_go(quantity)  # the samples that raised it
                out.append(
                    RedundancyFinding(
                        "withdrawn", quantity, "", fault.statistic, fault.threshold,
                        fault.test, pair.label,
                    )
                )  # fmt: skip
                continue
            fault.unit, named_by = own or self._kinematic_choice(pair, fault.onset)
            out.append(
                RedundancyFinding(
                    "isolated",
                    pair.quantity,
                    fault.unit,
                    fault.statistic,
                    fault.threshold,
                    fault.test,
                    pair.label,
                    named_by,
                )
            )
        return out

    def _let_go(self, quantity: str) -> None:
        """Every pair of ``quantity`` lets go of the samples its windows hold: they were taken
        while the quantity was at fault (or raised an alarm that has passed), and a window
        longer than the clearing one would raise the alarm again from them."""
        for state, pair in zip(self._state, self.model.pairs, strict=True):
            if pair.quantity == quantity:
                state.alarm, state.agree, state.history, state.spell = False, -1, [], []

    @staticmethod
    def _standing(pair: RedundantPair, state: _PairState, since: int) -> bool:
        """Whether the pair still disagrees ``since`` steps after the onset: the step statistic
        of the windows that lie after the onset over the threshold (a longer one still holds
        the samples that raised the alarm), or its first unit frozen."""
        z2 = _largest_z2(pair, state.departures, state.held, longest=since)
        frozen = pair.frozen_samples > 0 and state.repeat >= pair.frozen_samples
        return z2 > pair.threshold or frozen

    def _own_choice(self, pair: RedundantPair, onset: int) -> tuple[str, str] | None:
        """The gyro unit of the pair whose own readings since the onset give it away (see
        OWN_STUCK_SAMPLES), and how: one value repeated while the other unit's move, or a
        roughness risen against the other's; None where neither does (a bias: the kinematics
        judge)."""
        before, after = {}, {}
        for unit, signal in ((pair.first, pair.first_signal), (pair.second, pair.second_signal)):
            readings = self._readings.get(signal)
            if readings is None:
                return None  # not a gyro pair
            start = onset - OWN_GAP_STEPS - KINEMATIC_PRE_STEPS
            before[unit] = [v for k, v in readings if start <= k < onset - OWN_GAP_STEPS]
            after[unit] = [v for k, v in readings if k >= onset]
        stuck = [
            u for u, values in after.items()
            if len(values) >= OWN_STUCK_SAMPLES and len(set(values)) == 1
        ]  # fmt: skip
        if len(stuck) == 1:
            return stuck[0], "its readings: one value since the onset"
        if stuck:
            return None  # both repeat one value: neither stands out
        (b1, a1), (b2, a2) = ((_roughness(before[u]), _roughness(after[u])) for u in after)
        if min(b1, a1, b2, a2) <= 0.0:
            return None  # too few readings, or a unit without any change
        change = math.log((a1 / a2) / (b1 / b2))  # > 0: the first roughened against the second
        if abs(change) <= OWN_ROUGHNESS_LOG:
            return None
        rough, smooth = (pair.first, pair.second) if change > 0 else (pair.second, pair.first)
        return rough, f"its readings: {math.exp(abs(change)):.1f} times rougher against {smooth}"

    def _kinematic_choice(self, pair: RedundantPair, onset: int) -> tuple[str, str]:
        """The unit whose integrated Euler rates departed more from the attitude's change
        since the onset (less the rate of departure it had before it), and how it was chosen."""
        scores = {u: self._kinematic_departure(u, onset) for u in (pair.first, pair.second)}
        finite = {u: s for u, s in scores.items() if math.isfinite(s)}
        if not finite:
            return pair.first, "a guess: no attitude to tell the units apart"  # the tested unit
        return max(finite, key=finite.get), "the attitude kinematics"

    def _kinematic_departure(self, unit: str, onset: int) -> float:
        """How much the drift of this unit's kinematic residual changed at the onset (rad/s).

        The residual at each attitude sample is the unit's Euler rates integrated from the
        first sample minus the attitude's change; fitted per angle as ``c + s1 t + s2 (t -
        t_onset)+`` over KINEMATIC_PRE_STEPS before the onset and all after, ``s2`` is the
        bias the unit took on (in Euler rates), ``|s2|`` the score."""
        series = self._rates.get(unit, ())
        if not series:
            return math.nan
        first_step = self._step - len(series) + 1  # the step of series[0]
        samples = [(k, a) for k, a in self._attitude
                   if k >= max(first_step, onset - KINEMATIC_PRE_STEPS)]  # fmt: skip
        if len(samples) < 4 or samples[0][0] >= onset or samples[-1][0] <= onset:
            return math.nan
        rates = np.nan_to_num(np.vstack(list(series))) * self.model.dt
        cumulative = np.cumsum(rates, axis=0)  # through each step, from series[0]
        steps = np.array([k for k, _ in samples])
        angles = np.unwrap(np.vstack([a for _, a in samples]), axis=0)
        integrated = cumulative[steps - first_step] - cumulative[steps[0] - first_step]
        residual = integrated - (angles - angles[0])
        t = (steps - steps[0]) * self.model.dt
        after = np.clip((steps - onset) * self.model.dt, 0.0, None)
        design = np.column_stack([np.ones_like(t), t, after])
        ok = np.all(np.isfinite(residual), axis=1)
        if ok.sum() < 4:
            return math.nan
        coef, *_ = np.linalg.lstsq(design[ok], residual[ok], rcond=None)
        return float(np.linalg.norm(coef[2]))
