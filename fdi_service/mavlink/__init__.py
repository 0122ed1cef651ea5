"""MAVLink for the monitor: FDI dialect (generated at run time), sans-I/O codec, STATUSTEXT."""
