"""Blackboard keys the mission's leaves share (registered per leaf with READ/WRITE access).

One namespace, `/mission`; each key is written by one kind of leaf and read by the next ones.
"""
NAMESPACE = "/mission"

TARGET = "target"                  # Target found by Find: label, box, frame (pick objects)
PLACEMENT = "placement"            # Target found by the placement Find (bin / person)
LPLUS = "lplus"                    # learned 6x2 pseudoinverse feature Jacobian L+ (numpy)
DEPTH = "depth"                    # DepthResult: median depth for grasping and the camera pose it refers to
HOLDING = "holding"                # label of the object in the gripper, or None
VIEW_BLOCKERS = "view_blockers"    # held objects that hid the placement target from the hand camera (PlaceRetry)
LOWERED = "lowered"                # metres GoToPlacement lowered the hand over the target (Release rises back)
SCENE_CLEAR = "scene_clear"        # Find saw nothing and the annotator found no task object in its images
VANTAGE = "vantage"                # the place Find sweeps from: 0 the mission's first, k find.vantages_m[k - 1]
SKIP_LABELS = "skip_labels"        # labels not to pick again (placed, or given up after repeated failures)
LOG = "log"                        # MissionLog: per-object outcome and counters (app reads it for the report)
