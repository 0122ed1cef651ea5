"""The simulation core (pure, no I/O, no clocks): plant + autopilot + excitation + faults + sensors.

Step j (t_j = j dt), in this order, which is the timing convention shared with the service:

1. x(j) is the true state; the autopilot and the excitation give the command for step j.
2. The command is quantised to integer PWM through the airframe's [mavlink] mapping (and so
   limited to the servo travel); the plant gets exactly what a receiver of SERVO_OUTPUT_RAW
   decodes. Actuator faults turn that command into the applied controls.
3. The sensors read x(j): z = H x(j) + v(j), v ~ N(0, R); sensor faults change z; the frame
   sent at t_j is the physical form of z (``observables_from_state``).
4. The plant moves to x(j+1) with the applied controls held from t_j to t_{j+1}.

So every message stamped t_j describes step j, and the SERVO_OUTPUT_RAW stamped t_j is the
command applied from t_j to t_{j+1}. Random streams (seeded by ``seed``): process noise, sensor
noise, excitation and each spike/float fault have their own, and every stream is drawn every
step, so adding a fault never changes the other random numbers of a run.

Excitation: the default is the seeded doublets/3-2-1-1/sweeps about trim, flown by the linear
state-feedback autopilot; ``envelope`` (6-DOF plant only) instead flies a seeded schedule of
airspeeds, turns and climbs with the tracking autopilot of :mod:`sim_bridge.envelope`, in
Dryden turbulence. Either way the autopilot's demands go out as NAV_CONTROLLER_OUTPUT.

Where an actuator fault sits (``fault_site``): ``actuator`` (default) fails the actuator after
the servo output, so SERVO_OUTPUT_RAW shows the healthy command and only the aircraft's response
shows the fault; ``autopilot`` fails the output inside the autopilot, as the ALFA flights were
made, so SERVO_OUTPUT_RAW shows the failed output (and the plant gets exactly that).

Redundant units (``redundant_units``, off by default): the measured channels z are the
primary units (IMU 1, the ATTITUDE estimate, the baro, the pitot), and a second IMU, a second
attitude estimate (AHRS2) and a GPS altitude read the true state through their own errors
(:mod:`sim_bridge.units`), each from its own random stream, so a sensor fault (which acts on
z) hits one unit and the others keep reading right.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from fdi_service.model.linear_model import INPUT_NAMES, STATE_NAMES, LinearModel
from fdi_service.model.observables import Observables, observables_from_state
from sim_bridge.envelope import EnvelopeSpec, TrackingAutopilot, envelope_schedule
from sim_bridge.excitation import Manoeuvre, default_schedule, excitation
from sim_bridge.faults import ActuatorFaults, FaultSpec, SensorFaults
from sim_bridge.plant.autopilot import Autopilot
from sim_bridge.plant.linear import LinearPlant, _chol
from sim_bridge.plant.nonlinear import body_to_ned
from sim_bridge.telemetry import Frame, Home, NavDemand
from sim_bridge.units import RedundantUnits, UnitSensors

G0 = 9.80665
FAULT_SITES = ("actuator", "autopilot")


class ServoMapping(Protocol):
    """What the simulator needs of ``fdi_service.model.airframe.MavlinkMapping``."""

    def servo_pwm_from_controls(self, controls: np.ndarray) -> dict[int, float]: ...

    def controls_from_servo_pwm(self, pwm: Mapping[int, float]) -> np.ndarray: ...


@dataclass(frozen=True)
class SimConfig:
    duration: float = 100.0
    seed: int = 0
    fidelity: str = "linear"
    faults: tuple[FaultSpec, ...] = ()
    excitation: bool = True
    process_noise: bool = True
    measurement_noise: bool = True
    substeps: int = 10  # RK4 sub-steps per model step (nonlinear plant)
    home: Home = field(default_factory=Home)
    envelope: EnvelopeSpec | None = None  # fly the envelope (6-DOF) instead of the manoeuvres
    fault_site: str = "actuator"  # or "autopilot": the servo output shows the failed actuator
    redundant_units: bool = False  # also read IMU 2, AHRS2 and the GPS altitude (sim_bridge.units)

    def __post_init__(self) -> None:
        if self.fault_site not in FAULT_SITES:
            raise ValueError(f"fault site {self.fault_site!r}: allowed {', '.join(FAULT_SITES)}")
        if self.envelope is not None and self.fidelity != "nonlinear":
            raise ValueError("the envelope excitation needs --fidelity nonlinear (the 6-DOF plant)")


@dataclass(frozen=True)
class StepOutput:
    frame: Frame
    truth: dict[str, Any]


class Simulator:
    """Produces one :class:`StepOutput` per model step; deterministic for a config."""

    def __init__(
        self,
        config: SimConfig,
        model: LinearModel,
        mapping: ServoMapping,
        plant: Any | None = None,
        schedule: Sequence[Manoeuvre] | None = None,
    ):
        h_is_identity = model.H.shape == (model.n_states,) * 2 and np.allclose(model.H, np.eye(9))
        if tuple(model.state_names) != STATE_NAMES or not h_is_identity:
            raise ValueError(
                f"airframe model {model.name!r}: the simulator transmits the paper's 9 states "
                f"{', '.join(STATE_NAMES)} as sensor channels, so it needs those states and "
                f"H = I (this model has states {', '.join(model.state_names)} and H "
                f"{model.H.shape[0]}x{model.H.shape[1]})"
            )
        _check_travel(config.faults, mapping)
        self.config, self.model, self.mapping = config, model, mapping
        self.trim = model.trim
        self.dt = model.dt
        self.n_steps = math.floor(config.duration / self.dt + 1e-9) + 1
        self.plant = plant or LinearPlant(model, config.seed, config.process_noise)
        self.tracker = self._tracker(config)
        if schedule is None:
            rudder = getattr(mapping, "rudder_servo", None) is not None
            manoeuvres = config.excitation and self.tracker is None
            schedule = default_schedule(config.duration, config.seed, rudder=rudder)
            schedule = schedule if manoeuvres else ()
        self.schedule = tuple(schedule)
        self.autopilot = Autopilot()
        self.sensor_faults = SensorFaults(config.faults, seed=config.seed)
        self.actuator_faults = ActuatorFaults(
            config.faults, self.trim.inputs(), self.dt, seed=config.seed
        )
        self._r_chol = _chol(model.R)
        self._noise_rng = np.random.default_rng([config.seed, 2])
        self.units = (
            UnitSensors(self.dt, config.seed, config.measurement_noise)
            if config.redundant_units
            else None
        )
        self.step_index = 0
        self._north = self._east = self._yaw = 0.0

    def _tracker(self, config: SimConfig) -> TrackingAutopilot | None:
        if config.envelope is None or not config.excitation:
            return None
        params = getattr(self.plant, "params", None)
        if params is None:
            raise ValueError("the envelope excitation needs the 6-DOF plant (--fidelity nonlinear)")
        legs = envelope_schedule(config.duration, config.seed, config.envelope, self.trim.airspeed)
        return TrackingAutopilot(params, legs, self.dt, config.envelope)

    def _command(self, x: np.ndarray, t: float) -> tuple[np.ndarray, NavDemand]:
        """Absolute controls and the autopilot's demands at step time t."""
        if self.tracker is None:
            command = self.trim.inputs() + self.autopilot.command(x) + excitation(self.schedule, t)
            return command, self.autopilot.demands(x, self.trim)
        obs = self.plant.observables()
        heading = self.plant.truth()["state12"]["psi"]
        altitude = float(obs.altitude) - self.trim.altitude
        command = self.tracker.command(obs, altitude, heading, t)
        return command, self.tracker.demand

    def _quantised(self, controls: np.ndarray) -> tuple[dict[int, float], np.ndarray]:
        """Integer PWM per servo and the controls a receiver decodes from it."""
        pwm = self.mapping.servo_pwm_from_controls(controls)
        pwm = {k: float(round(v)) for k, v in pwm.items()}
        return pwm, np.asarray(self.mapping.controls_from_servo_pwm(pwm), dtype=float)

    def __iter__(self):
        while self.step_index < self.n_steps:
            yield self.step()

    def step(self) -> StepOutput:
        j, t = self.step_index, self.step_index * self.dt
        x = self.plant.state9()
        command, demand = self._command(x, t)
        pwm, commanded = self._quantised(command)
        applied = self.actuator_faults.apply(t, commanded)
        if self.config.fault_site == "autopilot":  # the failed output is what goes out
            pwm, applied = self._quantised(applied)

        z_true = self.model.H @ x
        v = self._r_chol @ self._noise_rng.standard_normal(self.model.n_measurements)
        if not self.config.measurement_noise:
            v = np.zeros_like(v)
        z_sent = self.sensor_faults.apply(t, z_true, v)
        frame = self._frame(j, t, z_sent, pwm, commanded, applied, demand)
        truth = self._truth(j, t, x, z_true, v, z_sent, commanded, applied, pwm)
        self.plant.step(applied)
        self._advance_track(x)
        self.step_index += 1
        return StepOutput(frame, truth)

    # ---- helpers ------------------------------------------------------------------------

    def _nav(self, x: np.ndarray) -> dict[str, float]:
        """Heading, position and ground velocity: from the 6-DOF state, or (linear plant) a
        dead-reckoned track at the trim airspeed, heading integrated from the yaw rate."""
        truth = self.plant.truth().get("state12")
        if truth is not None:
            s = truth
            vel = body_to_ned(s["phi"], s["theta"], s["psi"]) @ np.array([s["u"], s["v"], s["w"]])
            return {"yaw": s["psi"], "north": s["pn"], "east": s["pe"],
                    "vn": vel[0], "ve": vel[1], "vd": vel[2]}  # fmt: skip
        va = self.trim.airspeed + x[0]
        climb = self.trim.airspeed * x[3] - x[1]  # linear model's h row: hdot = u0 theta - w
        return {
            "yaw": self._yaw,
            "north": self._north,
            "east": self._east,
            "vn": va * math.cos(self._yaw),
            "ve": va * math.sin(self._yaw),
            "vd": -climb,
        }

    def _advance_track(self, x: np.ndarray) -> None:
        if "state12" in self.plant.truth():
            return
        va = self.trim.airspeed + x[0]
        self._north += va * math.cos(self._yaw) * self.dt
        self._east += va * math.sin(self._yaw) * self.dt
        obs = observables_from_state(x, self.trim)
        self._yaw = (self._yaw + float(obs.r) * self.dt) % (2 * math.pi)

    def _frame(
        self, j: int, t: float, z: np.ndarray, pwm: dict, commanded: np.ndarray, applied,
        demand: NavDemand,
    ) -> Frame:  # fmt: skip
        obs = observables_from_state(z, self.trim)
        x_true = self.plant.state9()
        true_obs = observables_from_state(x_true, self.trim)
        nav = self._nav(x_true)
        th, ph = float(true_obs.pitch), float(true_obs.roll)
        if hasattr(self.plant, "specific_force"):
            accel = self.plant.specific_force(applied)
        else:  # linear plant: the specific force of steady flight at the true attitude
            accel = (
                G0 * math.sin(th),
                -G0 * math.cos(th) * math.sin(ph),
                -G0 * math.cos(th) * math.cos(ph),
            )
        return Frame(
            step=j,
            time_s=t,
            airspeed=float(obs.airspeed),
            alpha=float(obs.alpha),
            beta=float(obs.beta),
            roll=float(obs.roll),
            pitch=float(obs.pitch),
            p=float(obs.p),
            q=float(obs.q),
            r=float(obs.r),
            altitude=float(obs.altitude),
            yaw=nav["yaw"],
            north=nav["north"],
            east=nav["east"],
            v_north=nav["vn"],
            v_east=nav["ve"],
            v_down=nav["vd"],
            accel=accel,
            servo_pwm=pwm,
            throttle=float(applied[1] if self.config.fault_site == "autopilot" else commanded[1]),
            nav=demand,
            units=self._units(true_obs, accel, nav["yaw"]),
        )

    def _units(
        self, true_obs: Observables, accel: tuple[float, float, float], yaw: float
    ) -> RedundantUnits | None:
        """The redundant units' readings of the true state (None when they are off)."""
        if self.units is None:
            return None
        rates = (float(true_obs.p), float(true_obs.q), float(true_obs.r))
        attitude = (float(true_obs.roll), float(true_obs.pitch), float(yaw))
        return self.units.read(rates, tuple(accel), attitude, float(true_obs.altitude))

    def _truth(self, j, t, x, z_true, v, z_sent, commanded, applied, pwm) -> dict[str, Any]:
        names = self.model.state_names
        trim_u = self.trim.inputs()
        record: dict[str, Any] = {
            "time_s": round(t, 9),
            "step": j,
            "state": _named(names, x),
            "z_true": _named(self.model.measurement_names, z_true),
            "noise": _named(self.model.measurement_names, v),
            "z_sent": _named(self.model.measurement_names, z_sent),
            "commanded": _named(INPUT_NAMES, commanded),
            "applied": _named(INPUT_NAMES, applied),
            "commanded_input": _named(INPUT_NAMES, commanded - trim_u),
            "applied_input": _named(INPUT_NAMES, applied - trim_u),
            "servo_pwm": {str(k): int(p) for k, p in sorted(pwm.items())},
            "faults": [f.to_dict() for f in self.config.faults if f.active(t)],
        }
        record.update(self.plant.truth())
        return record


def _check_travel(faults: Sequence[FaultSpec], mapping: ServoMapping) -> None:
    """A hard-over beyond the surface travel cannot happen: refuse it, naming the limit."""
    center, top = getattr(mapping, "pwm_center_us", None), getattr(mapping, "pwm_max_us", None)
    per_rad = getattr(mapping, "pwm_per_rad", None)
    if None in (center, top, per_rad):
        return
    travel = (top - center) / per_rad
    for f in faults:
        if f.kind == "hardover" and f.target != "throttle" and abs(f.magnitude) > travel + 1e-9:
            raise ValueError(
                f"fault {f.spec}: position {f.magnitude:g} rad is beyond the surface travel "
                f"+-{travel:.4f} rad (+-{math.degrees(travel):.1f} deg) of this airframe"
            )


def _named(names: Sequence[str], values: np.ndarray) -> dict[str, float | None]:
    """Name -> float, NaN as None (JSON has no NaN)."""
    return {n: (float(v) if math.isfinite(v) else None) for n, v in zip(names, values, strict=True)}
