"""The pybullet HSR simulation, a separate process (`python -m sim_driver`) that looks like an HSR
on the wire. Shares with drivers/ only the wire format, the robot description, the config file
format and the atomic file writer (sim_driver/README.md)."""
