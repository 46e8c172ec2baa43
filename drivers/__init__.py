"""The robot: one async interface (interface.py) over zenoh for the simulated and the real HSR,
the wire format, the robot description and the config file format. The bottom layer: imports no
other part of ClickBot."""
