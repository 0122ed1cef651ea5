"""Supervisor settings, read from the [supervisor] table of the configuration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from fdi_service.config import ConfigError, default_config, section_to_dataclass


@dataclass(frozen=True)
class SupervisorConfig:
    detector: Literal["paper", "windowed"] = "windowed"
    isolation: Literal["paper", "default"] = "default"
    alpha: float = 0.05
    adaptation_window: int = 10
    isolation_steps: int = 20
    detector_windows: tuple[int, ...] = (5, 50)
    glr_window: int = 20
    false_alarm_probability: float = 1e-7
    clear_window: int = 30
    clear_probability: float = 0.01
    startup_holdoff_steps: int = 20
    max_abs_value: float = 1e6
    dropout_steps: int = 10
    frozen_steps: int = 10
    bank_lookback: int = 8
    unknown_input_std: float = 1.0
    actuator_bias_std: float = 0.0005
    actuator_bias_initial_std: float = 0.3
    actuator_effectiveness_std: float = 0.0005
    actuator_effectiveness_initial_std: float = 1.0

    @classmethod
    def from_config(cls, section: dict[str, Any] | None = None) -> SupervisorConfig:
        merged = dict(default_config()["supervisor"])
        merged.update(section or {})
        return section_to_dataclass(cls, merged, "supervisor")

    def validate(self) -> None:
        choices = {"detector": ("paper", "windowed"), "isolation": ("paper", "default")}
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise ConfigError(
                    f"supervisor.{key}", getattr(self, key), f"must be one of {', '.join(allowed)}"
                )
        probabilities = {
            "alpha": self.alpha,
            "false_alarm_probability": self.false_alarm_probability,
            "clear_probability": self.clear_probability,
        }
        for key, value in probabilities.items():
            if not 0.0 < value < 1.0:
                raise ConfigError(f"supervisor.{key}", value, "must be strictly between 0 and 1")
        positive = {
            "adaptation_window": self.adaptation_window,
            "clear_window": self.clear_window,
            "dropout_steps": self.dropout_steps,
        }
        for key, value in positive.items():
            if value < 1:
                raise ConfigError(f"supervisor.{key}", value, "must be a whole number >= 1")
        if not self.detector_windows or min(self.detector_windows) < 1:
            raise ConfigError(
                "supervisor.detector_windows",
                list(self.detector_windows),
                "must be whole numbers >= 1",
            )
        if not 1 <= self.isolation_steps <= 200:
            raise ConfigError(
                "supervisor.isolation_steps",
                self.isolation_steps,
                "must be 1..200 (the paper advises 10 <= m <= 30)",
            )
        if not self.max_abs_value > 0:
            raise ConfigError("supervisor.max_abs_value", self.max_abs_value, "must be > 0")
        if self.startup_holdoff_steps < 0:
            raise ConfigError(
                "supervisor.startup_holdoff_steps", self.startup_holdoff_steps, "must be >= 0"
            )
        if self.frozen_steps < 0:
            raise ConfigError("supervisor.frozen_steps", self.frozen_steps, "must be >= 0 (0: off)")
        if self.glr_window < 0:
            raise ConfigError("supervisor.glr_window", self.glr_window, "must be >= 0 (0: off)")
        if self.bank_lookback < 0:
            raise ConfigError("supervisor.bank_lookback", self.bank_lookback, "must be >= 0")
        for key in (
            "unknown_input_std",
            "actuator_bias_std",
            "actuator_bias_initial_std",
            "actuator_effectiveness_std",
            "actuator_effectiveness_initial_std",
        ):
            if not getattr(self, key) > 0:
                raise ConfigError(f"supervisor.{key}", getattr(self, key), "must be > 0")
