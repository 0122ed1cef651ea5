"""sim-bridge: the bundled ZAGI software-in-the-loop simulator (MAVLink 2 over UDP, faults)."""
