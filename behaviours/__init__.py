"""The behaviour tree: the paper's tasks as py_trees leaves (Find, Servo, Depth, Grasp, Place) and
the TFOD failure decorators. Imports models/ and drivers/, never app/."""
