"""Fresh mission state on the py_trees blackboard (the keys of behaviours/keys.py)."""
from __future__ import annotations

import py_trees

from behaviours import keys
from behaviours.mission_log import MissionLog


def init_blackboard(lplus=None) -> MissionLog:
    """Fresh mission state on the blackboard; returns the MissionLog the leaves will fill."""
    bb = py_trees.blackboard.Client(name="mission", namespace=keys.NAMESPACE)
    mission_log = MissionLog()
    for key, value in ((keys.TARGET, None), (keys.PLACEMENT, None), (keys.LPLUS, lplus), (keys.DEPTH, None),
                       (keys.HOLDING, None), (keys.LOWERED, 0.0), (keys.SCENE_CLEAR, False), (keys.VANTAGE, 0),
                       (keys.SKIP_LABELS, {}), (keys.VIEW_BLOCKERS, frozenset()), (keys.LOG, mission_log)):
        bb.register_key(key=key, access=py_trees.common.Access.WRITE)
        bb.set(key, value)
    return mission_log
