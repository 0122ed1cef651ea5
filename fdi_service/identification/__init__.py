"""System identification of the user's own aircraft from nominal flight logs (pure numpy).

signals.py      MAVLink messages -> named signals on the monitor's dt grid (also used online)
servo_map.py    which servo output drives which part (flag, SERVOn_FUNCTION parameters, elevons)
command_path.py the autopilot's command path: each servo output predicted from the autopilot's
                own demands and the aircraft's state, its noise, and detector thresholds
fit_report.py   held-out prediction errors and excitation warnings
airframe_file.py the identified airframe TOML (schema, provenance), written and read back
"""
