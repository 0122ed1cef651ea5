"""Ingest: MAVLink and DataFlash messages -> measurement and control vectors on the model's dt."""

from fdi_service.ingest.assembler import Sample, SampleAssembler
from fdi_service.ingest.config import IngestConfig, LimitsConfig, SourcesConfig

__all__ = ["IngestConfig", "LimitsConfig", "Sample", "SampleAssembler", "SourcesConfig"]
