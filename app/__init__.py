"""The application: CLI, mission composition, TFOD store, trainer, annotation page, benchmarks.

Top layer: imports behaviours/, models/, drivers/ (and sim_driver/ only to start or configure the
simulator); app/evaluation/ is the one part that reads simulator ground truth.
"""
