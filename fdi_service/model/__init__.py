"""Airframe data, trim, linearisation and discretisation into the paper's 9-state model."""

from fdi_service.model.linear_model import (
    INPUT_NAMES,
    STATE_NAMES,
    LinearModel,
)

__all__ = ["INPUT_NAMES", "STATE_NAMES", "LinearModel"]
