"""The redundant units an ArduPlane streams besides its primary sensors (pure numpy, no I/O).

The primary units are the simulator's measured channels z = H x + v (IMU 1's gyros, the
attitude estimate of ATTITUDE, the baro altitude, the pitot); sensor faults act on them alone.
The units here read the true state through their own errors, so a fault of a primary unit
shows as a disagreement between two units of one quantity, as on a real aircraft:

- IMU 2 (SCALED_IMU2): ``w2 = (I + M) w + b + v2``, the true body rates ``w`` through a small
  misalignment and scale matrix ``M`` (a unit mounted slightly differently: scale errors and
  cross-axis coupling of a per cent or so) plus a fixed offset ``b`` of a few mrad/s and its
  own white noise ``v2``. ``M`` and ``b`` are the installation's: drawn from
  ``installation_seed``, the same on every flight of one aircraft whatever the flight's seed.
- AHRS2: a second attitude estimate, the true roll, pitch and yaw plus its own white noise.
- GPS altitude (GPS_RAW_INT): the true altitude plus a first-order Gauss-Markov error (a slow
  random walk of standard deviation ``GPS_WALK_M`` with time constant ``GPS_WALK_S``) and white
  noise, independent of the baro.
- WIND: the mean wind of the turbulence model (the Dryden gusts have zero mean, so 0).

Each unit draws from its own random stream (seeded by the flight's seed) at every step, so the
primary channels' random numbers are the same with or without the redundant units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

IMU2_NOISE = 0.005  # rad/s, as IMU 1's (the ZAGI model's R for p, q, r)
IMU2_OFFSET_SD = 0.003  # rad/s, spread of the installation's fixed gyro offsets
IMU2_SCALE_SD = 0.005  # spread of the installation's scale errors (diagonal of M)
IMU2_COUPLING_SD = 0.01  # spread of its cross-axis coupling (off-diagonal of M)
AHRS2_NOISE = 0.005  # rad, as ATTITUDE's (the ZAGI model's R for theta, phi)
GPS_WALK_M = 1.0  # m, standard deviation of the GPS altitude's slow error
GPS_WALK_S = 300.0  # s, its time constant (the satellites' geometry changes slowly)
GPS_NOISE_M = 0.3  # m, the GPS altitude's white noise
INSTALLATION_SEED = 2026  # one aircraft: the same IMU 2 installation on every flight


@dataclass(frozen=True)
class RedundantUnits:
    """What the redundant units read at one step (SI units, radians, body axes)."""

    imu2_rates: tuple[float, float, float]  # p, q, r of IMU 2, rad/s
    imu2_accel: tuple[float, float, float]  # specific force of IMU 2, m/s^2
    ahrs2: tuple[float, float, float]  # roll, pitch, yaw of AHRS2, rad
    gps_altitude: float  # m AMSL
    wind: tuple[float, float, float]  # direction it blows from (rad), speed, speed up (m/s)


@dataclass(frozen=True)
class Installation:
    """IMU 2's mounting relative to IMU 1: ``(I + misalignment)`` and the fixed offset."""

    misalignment: np.ndarray  # 3x3
    offset: np.ndarray  # rad/s, 3

    @classmethod
    def drawn(cls, seed: int = INSTALLATION_SEED) -> Installation:
        rng = np.random.default_rng([seed, 71])
        m = rng.normal(0.0, IMU2_COUPLING_SD, (3, 3))
        m[np.diag_indices(3)] = rng.normal(0.0, IMU2_SCALE_SD, 3)
        return cls(m, rng.normal(0.0, IMU2_OFFSET_SD, 3))


class UnitSensors:
    """The redundant units' readings, step by step, for one flight (seeded by its seed)."""

    def __init__(
        self,
        dt: float,
        seed: int,
        noise: bool = True,
        installation: Installation | None = None,
    ) -> None:
        self.dt = dt
        self.noise = noise
        self.installation = installation or Installation.drawn()
        self._imu_rng = np.random.default_rng([seed, 72])
        self._ahrs_rng = np.random.default_rng([seed, 73])
        self._gps_rng = np.random.default_rng([seed, 74])
        self._walk_keep = math.exp(-dt / GPS_WALK_S)
        self._walk_drive = GPS_WALK_M * math.sqrt(1.0 - self._walk_keep**2)
        self._walk = GPS_WALK_M * float(self._gps_rng.standard_normal()) if noise else 0.0

    def read(
        self,
        rates: tuple[float, float, float],
        accel: tuple[float, float, float],
        attitude: tuple[float, float, float],
        altitude: float,
    ) -> RedundantUnits:
        """The units' readings of the true body rates, specific force, Euler angles (roll,
        pitch, yaw) and altitude at this step."""
        scale = 1.0 if self.noise else 0.0
        draws = self._imu_rng.standard_normal(3) * IMU2_NOISE * scale
        w = np.asarray(rates, dtype=float)
        inst = self.installation
        imu2 = w + inst.misalignment @ w + inst.offset + draws
        ahrs = np.asarray(attitude, dtype=float)
        ahrs = ahrs + self._ahrs_rng.standard_normal(3) * AHRS2_NOISE * scale
        white, drive = self._gps_rng.standard_normal(2) * scale
        self._walk = self._walk_keep * self._walk + self._walk_drive * drive
        gps = altitude + self._walk + GPS_NOISE_M * white
        return RedundantUnits(
            imu2_rates=(float(imu2[0]), float(imu2[1]), float(imu2[2])),
            imu2_accel=tuple(float(a) for a in accel),
            ahrs2=(float(ahrs[0]), float(ahrs[1]), float(ahrs[2])),
            gps_altitude=float(gps),
            wind=(0.0, 0.0, 0.0),
        )
