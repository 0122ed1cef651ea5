"""The bundled airframe files (``*.toml`` beside this module) and the loader that reads any
airframe file, whichever format it has.

``"physical"`` and ``"linear"`` files give the paper's linear model (:mod:`fdi_service.model.
airframe`); ``"identified"`` files, written by ``fdi-service identify``, give the command-path
model (:mod:`fdi_service.identification.airframe_file`). The choice sits here, above both, so
the model does not import the identification.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from fdi_service.model.airframe import (
    Airframe,
    airframe_from_document,
    bundled_airframe_path,
    read_airframe_document,
)

if TYPE_CHECKING:
    from fdi_service.identification.airframe_file import IdentifiedAirframe

__all__ = ["bundled_airframe_path", "load_airframe"]


def load_airframe(name_or_path: str | Path = "zagi") -> Airframe | IdentifiedAirframe:
    """A bundled airframe (fdi_service/airframes/<name>.toml) or any airframe .toml file.

    An ``"identified"`` file loads as an :class:`IdentifiedAirframe`, the others as an
    :class:`Airframe`; a missing, unreadable or bad file raises ConfigError naming it.
    """
    source, doc = read_airframe_document(name_or_path)
    if doc.get("format") == "identified":
        # only now: a daemon on a model airframe never loads the identification
        from fdi_service.identification.airframe_file import load_identified

        return load_identified(doc, source)
    return airframe_from_document(doc, source)
