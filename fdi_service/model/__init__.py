"""Airframe data, trim, linearisation and discretisation into the paper's 9-state model."""

from __future__ import annotations

from pathlib import Path

from fdi_service.model.linear_model import (
    INPUT_NAMES,
    STATE_NAMES,
    LinearModel,
)


def load_model(name_or_path: str | Path = "zagi") -> LinearModel:
    """The discrete linear model (eq. A-3) of a bundled airframe name or an airframe .toml path.

    Same as ``load_model_airframe(name_or_path).linear_model()``; raises ConfigError on a bad
    file (an identified airframe, which has no such model, included).
    """
    from fdi_service.model.airframe import load_model_airframe  # scipy only when a model is built

    return load_model_airframe(name_or_path).linear_model()


__all__ = ["INPUT_NAMES", "STATE_NAMES", "LinearModel", "load_model"]
