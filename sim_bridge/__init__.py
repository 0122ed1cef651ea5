"""sim-bridge: the bundled ZAGI software-in-the-loop simulator (MAVLink 2 over UDP, faults)."""

from pathlib import Path

# `fdi-service identify --config` for simulator logs, whose flights are alike (the file says why)
IDENTIFY_CONFIG = Path(__file__).with_name("identify.toml")
