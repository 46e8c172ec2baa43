"""TFOD failure decorators on the real leaf lifecycle, real TFOD store, real zenoh robot process.

A forced failure of each task creates exactly one pending example of that task (with the time,
robot pose and detector version); after a person annotates it and the detector is re-fitted the
retried task succeeds; a Find failure whose images hold no task object ends the mission.
"""
import asyncio

import numpy as np
import py_trees
import pytest
from helpers import SameBoxesLearner, ScriptedTask, synthetic_robot, tick_until
from py_trees.common import Status

from app.annotators import HumanAnnotator
from app.config import load_config
from app.missions import store_saver
from app.tfod_store import TfodStore
from behaviours import keys
from behaviours.async_task import AsyncTask
from behaviours.blackboard import init_blackboard
from behaviours.failure import TASKS
from behaviours.mission_loop import MissionLoop
from behaviours.services import MissionServices
from behaviours.tfod import TfodLearner, TfodOnFailure
from drivers.zenoh_driver import ZenohDriver


@pytest.fixture(scope="module")
def robot():
    with synthetic_robot() as endpoint:
        yield endpoint


class Versions:
    """Counts refits (the detector's version) — the trainer's part is tested in test_store_trainer."""

    def __init__(self):
        self.version = 0

    async def refit(self):
        self.version += 1
        return self.version, 0.0


def make_services(cfg, driver, store, annotator, versions):
    learner = TfodLearner(save=store_saver(store), annotate=annotator.annotate, refit=versions.refit,
                          detector_version=lambda: versions.version, robot_pose=driver.base_pose)
    return MissionServices(cfg=cfg, driver=driver, perception=None, learner=learner)


@pytest.mark.parametrize("task", TASKS)
async def test_forced_failure_creates_one_pending_example_of_its_task(robot, tmp_path, task):
    cfg = load_config()
    store = TfodStore(tmp_path / "store")
    versions = Versions()
    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        leaf = ScriptedTask("Forced", task, fail_times=1)
        deco = TfodOnFailure(task, leaf)
        tree = py_trees.trees.BehaviourTree(MissionLoop(py_trees.composites.Sequence(
            "Pass", memory=True, children=[deco])))
        tree.setup(services=make_services(cfg, driver, store, HumanAnnotator(store, poll_s=0.05), versions))
        await tick_until(tree, lambda: deco.learning)
        await asyncio.sleep(0.2)
        tree.tick()
        pending = store.pending()
        assert len(pending) == 1, pending
        entry = pending[0]
        assert entry["task"] == task and entry["reason"] == "forced failure 1"
        # the failure frame's stamp (the synthetic robot's first frame is stamped 0.0)
        assert entry["detector_version"] == 0 and entry["robot_pose"] is not None
        assert entry["stamp"] == leaf.last_frame.stamp
        assert deco.status == Status.RUNNING and leaf.runs == 1      # waits for annotation, no re-run
        tree.interrupt()


async def test_retry_after_annotation_succeeds(robot, tmp_path):
    cfg = load_config()
    store = TfodStore(tmp_path / "store")
    versions = Versions()
    mission_log = init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        find = ScriptedTask("Find", "find", fail_times=0)
        depth = ScriptedTask("Depth", "depth", fail_times=1)
        seq = py_trees.composites.Sequence("Pass", memory=True, children=[
            TfodOnFailure("find", find), TfodOnFailure("depth", depth)])
        tree = py_trees.trees.BehaviourTree(seq)
        tree.setup(services=make_services(cfg, driver, store, HumanAnnotator(store, poll_s=0.05), versions))

        async def person():
            while not store.pending():
                await asyncio.sleep(0.05)
            image = store.pending()[0]
            store.annotate(image["id"], [(10, 10, 60, 50, "mug")])

        helper = asyncio.create_task(person())
        await tick_until(tree, lambda: seq.status == Status.FAILURE)     # learned, then failed for a retry
        await helper
        assert versions.version == 1 and depth.runs == 1
        assert mission_log.updates[-1].annotated == 1 and mission_log.updates[-1].refitted
        await tick_until(tree, lambda: seq.status == Status.SUCCESS)     # retried from Find
        assert find.runs == 2 and depth.successes == 1
        counters = store.counters()
        assert counters["examples"]["depth"] == 1 and counters["clicks"] == 1
        assert counters["annotation_seconds"] == pytest.approx(7.0)


async def test_an_update_that_ended_just_before_the_mission_stopped_is_in_the_mission_log(robot, tmp_path):
    # the mission stopped (Ctrl-C) after the fit and before the next tick: the report still has the update
    cfg = load_config()
    store = TfodStore(tmp_path / "store")
    versions = Versions()
    mission_log = init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        deco = TfodOnFailure("depth", ScriptedTask("Depth", "depth", fail_times=1))
        tree = py_trees.trees.BehaviourTree(deco)
        tree.setup(services=make_services(cfg, driver, store, HumanAnnotator(store, poll_s=0.05), versions))
        await tick_until(tree, lambda: store.pending())
        store.annotate(store.pending()[0]["id"], [(10, 10, 60, 50, "mug")])
        while versions.version == 0 or not deco._learning.done():        # learned; no tick since
            await asyncio.sleep(0.01)
        tree.interrupt()
        assert len(mission_log.updates) == 1 and mission_log.updates[0].annotated == 1


@pytest.mark.parametrize("task, missed, wanted, boxed, refits", [
    ("place", True, ("bin",), [], False),            # a held sugar box hid the bin: nothing to learn
    ("place", True, ("bin",), ["bin"], True),        # the bin was there and missed: learn it
    ("place", False, ("bin",), [], True),            # F fired on the boxes it saw (a jump): they were wrong
    ("servo", True, ("domino",), ["mug"], False),    # the domino out of view: boxes of others do not help
    ("servo", True, ("domino",), ["domino"], True),
    ("find", True, ("mug",), ["cup"], True),         # the pick Find learns objects it has no label for yet
])
async def test_a_missed_target_the_person_does_not_box_either_is_not_refitted_for(task, missed, wanted, boxed,
                                                                                   refits):
    from behaviours.failure import FailureImage, TaskFailure
    from behaviours.tfod import AnnotationResult

    versions = Versions()

    async def annotate(ids, failure, done_labels, placed_labels=()):
        return AnnotationResult(annotated=ids if boxed else [], negatives=[] if boxed else ids, boxes=len(boxed),
                                seconds=7.0 * len(boxed), labels=list(boxed))

    learner = TfodLearner(save=lambda failure, pose, version: [1], annotate=annotate, refit=versions.refit,
                          detector_version=lambda: versions.version, robot_pose=lambda: None)
    image = FailureImage(np.zeros((8, 8, 3), np.uint8), 0.0, np.eye(4))
    outcome = await learner.learn(TaskFailure(task, "lost", [image], labels=wanted, missed=missed))
    assert outcome.refitted is refits and versions.version == (1 if refits else 0)
    assert outcome.target_unseen is (not refits)


async def test_find_failure_without_task_objects_ends_the_mission(robot, tmp_path):
    cfg = load_config()
    store = TfodStore(tmp_path / "store")
    versions = Versions()
    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        find = ScriptedTask("Find", "find", fail_times=99)
        root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
            TfodOnFailure("find", find)]))
        tree = py_trees.trees.BehaviourTree(root)
        tree.setup(services=make_services(cfg, driver, store, HumanAnnotator(store, poll_s=0.05), versions))

        async def person():
            while not store.pending():
                await asyncio.sleep(0.05)
            store.mark_negative(store.pending()[0]["id"])

        helper = asyncio.create_task(person())
        await tick_until(tree, lambda: root.status == Status.SUCCESS)
        await helper
        bb = py_trees.blackboard.Blackboard
        assert bb.storage[f"{keys.NAMESPACE}/{keys.SCENE_CLEAR}"] is True
        assert store.counters()["images"]["negative"] == 1 and find.runs == 1


async def test_without_tfod_a_failure_teaches_nothing_and_find_failing_ends_the_mission(robot, tmp_path):
    cfg = load_config()
    store = TfodStore(tmp_path / "store")
    versions = Versions()
    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        find = ScriptedTask("Find", "find", fail_times=0)
        depth = ScriptedTask("Depth", "depth", fail_times=99)
        root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
            TfodOnFailure("find", find), TfodOnFailure("depth", depth)]), max_attempts=2)
        services = make_services(cfg, driver, store, HumanAnnotator(store, poll_s=0.05), versions)
        services.learner.enabled = False
        tree = py_trees.trees.BehaviourTree(root)
        tree.setup(services=services)
        await tick_until(tree, lambda: depth.runs >= 2)          # Depth's failure retried from Find, no update
        find.fail_times = 99                                     # then Find sees nothing any more
        await tick_until(tree, lambda: root.status == Status.SUCCESS)
    assert store.counters()["images"] == {s: 0 for s in store.counters()["images"]}      # nothing saved
    assert versions.version == 0                                                          # nor refitted
    assert py_trees.blackboard.Blackboard.storage[f"{keys.NAMESPACE}/{keys.SCENE_CLEAR}"] is True


async def test_the_oracle_boxes_the_view_with_an_object_still_to_do(tmp_path):
    """Find failed with the tidied objects in one view and the last one to do in another: the one image
    annotated per update must be the latter, or the mission would end 'scene clear' with it still out."""
    import types

    import numpy as np

    from app.evaluation.oracle import OracleAnnotator

    truth = {1.0: [("lego_brick", (10, 10, 60, 50)), ("domino", (100, 10, 140, 60))],    # both in the bin
             2.0: [("marker", (200, 200, 260, 230))]}

    class Sim:
        def boxes(self, stamp, camera):
            return types.SimpleNamespace(boxes=[{"label": label, "box": box, "kind": "object"}
                                                for label, box in truth[stamp]])

    cfg = load_config()
    store = TfodStore(tmp_path / "store")
    image = np.zeros((480, 640, 3), np.uint8)
    ids = store.add_failure([image, image], "find", "no detection in all 2 find images", stamp=2.0,
                            robot_pose=np.eye(4), detector_version=1)
    failure = types.SimpleNamespace(task="find", images=[types.SimpleNamespace(stamp=1.0),
                                                         types.SimpleNamespace(stamp=2.0)])
    result = await OracleAnnotator(store, Sim(), cfg).annotate(ids, failure, ("lego_brick", "domino"))
    assert result.annotated == [ids[1]] and result.labels == ["marker"]
    fresh = await OracleAnnotator(TfodStore(tmp_path / "other"), Sim(), cfg).annotate(
        TfodStore(tmp_path / "other").add_failure([image, image], "find", "r", stamp=2.0, robot_pose=np.eye(4),
                                                  detector_version=1), failure)
    assert sorted(fresh.labels) == ["domino", "lego_brick"]             # nothing done yet: the busier view


async def test_a_find_view_of_only_tidied_objects_costs_no_click(tmp_path):
    """The last Find of a mission sees the tidied objects in the bin: nothing new, and no box drawn."""
    import types

    import numpy as np

    from app.evaluation.oracle import OracleAnnotator

    class Sim:
        def boxes(self, stamp, camera):
            return types.SimpleNamespace(boxes=[{"label": "lego_brick", "box": (10, 10, 60, 50), "kind": "object"},
                                                {"label": "domino", "box": (100, 10, 140, 60), "kind": "object"}])

    store = TfodStore(tmp_path / "store")
    image = np.zeros((480, 640, 3), np.uint8)
    failure = types.SimpleNamespace(task="find", images=[types.SimpleNamespace(stamp=1.0)])
    ids = store.add_failure([image], "find", "no detection in all 1 find images", stamp=1.0,
                            robot_pose=np.eye(4), detector_version=1)
    oracle = OracleAnnotator(store, Sim(), load_config())
    result = await oracle.annotate(ids, failure, ("lego_brick", "domino"))
    assert result.boxes == 0 and oracle.clicks == 0 and result.annotated == [] and result.labels == []
    servo = types.SimpleNamespace(task="servo", images=failure.images)   # other tasks box what they see
    assert (await oracle.annotate(ids, servo, ("lego_brick", "domino"))).boxes == 2


async def test_the_oracle_leaves_objects_already_placed_unboxed_and_unknown_to_the_fit(tmp_path):
    """Late in a clutter mission a Grasp view holds the objects already in the bin beside the one to
    pick: only the latter is boxed (one click, not three), the image says which it left unboxed, and
    the fit takes those for unknown there, not for background. A view of placed objects alone is
    neither annotated nor a negative. With mission.oracle_boxes_placed every object is boxed."""
    import types

    from app.annotators import training_examples
    from app.evaluation.oracle import OracleAnnotator

    truth = {1.0: [("lego_brick", (10, 10, 60, 50)), ("domino", (100, 10, 140, 60)), ("mug", (300, 300, 360, 380))],
             2.0: [("lego_brick", (10, 10, 60, 50))]}

    class Sim:
        def boxes(self, stamp, camera):
            return types.SimpleNamespace(boxes=[{"label": label, "box": box, "kind": "object"}
                                                for label, box in truth[stamp]])

    image = np.zeros((480, 640, 3), np.uint8)
    failure = types.SimpleNamespace(task="grasp", images=[types.SimpleNamespace(stamp=1.0),
                                                          types.SimpleNamespace(stamp=2.0)])
    placed = ("lego_brick", "domino")
    cfg = load_config()
    store = TfodStore(tmp_path / "store")
    ids = store.add_failure([image, image], "grasp", "boxes disagree", stamp=2.0, robot_pose=np.eye(4),
                            detector_version=1)
    result = await OracleAnnotator(store, Sim(), cfg).annotate(ids, failure, placed + ("sponge",), placed)
    assert result.boxes == 1 and result.labels == ["mug"] and result.annotated == [ids[0]]
    assert result.negatives == [] and store.image(ids[1])["state"] == "pending"
    assert store.image(ids[0])["unboxed_labels"] == ["domino", "lego_brick"]
    coco = training_examples(store.examples().coco, cfg)
    names = {c["id"]: c["name"] for c in coco["categories"]}
    (scoped,) = [i for i in coco["images"] if i["id"] == ids[0]]
    assert "mug" in names.values() and not {"lego_brick", "domino"} & {names[c] for c in scoped["neg_category_ids"]}
    boxing_all = load_config(None, ["mission.oracle_boxes_placed=true"])
    other = TfodStore(tmp_path / "other")
    ids = other.add_failure([image, image], "grasp", "r", stamp=2.0, robot_pose=np.eye(4), detector_version=1)
    result = await OracleAnnotator(other, Sim(), boxing_all).annotate(ids, failure, placed, placed)
    assert result.boxes == 3 and "unboxed_labels" not in other.image(ids[0])


async def test_told_the_trials_objects_the_oracle_boxes_them_only_and_leaves_the_clutter_unboxed(tmp_path):
    """A clutter trial names its three objects (find.targets): the person boxes the domino, not the
    mug and sponge it lies among (one click, not three), says so in the image's `unboxed_labels`, and
    a view of clutter alone is neither annotated nor a negative. Place's bin is boxed as before."""
    import types

    from app.evaluation.oracle import OracleAnnotator

    truth = {1.0: [("domino", (10, 10, 60, 50)), ("mug", (60, 10, 120, 60)), ("sponge", (0, 50, 60, 90))],
             2.0: [("mug", (300, 300, 360, 380))], 3.0: [("bin", (100, 100, 300, 200)), ("mug", (0, 0, 50, 50))]}

    class Sim:
        def boxes(self, stamp, camera):
            return types.SimpleNamespace(boxes=[{"label": label, "box": box, "kind": "object"}
                                                for label, box in truth[stamp]])

    image = np.zeros((480, 640, 3), np.uint8)
    cfg = load_config(None, ["find.targets=[domino, marker, lego_brick]"])
    store = TfodStore(tmp_path / "store")
    failure = types.SimpleNamespace(task="servo", images=[types.SimpleNamespace(stamp=1.0),
                                                          types.SimpleNamespace(stamp=2.0)])
    ids = store.add_failure([image, image], "servo", "lost", stamp=2.0, robot_pose=np.eye(4), detector_version=1)
    oracle = OracleAnnotator(store, Sim(), cfg)
    result = await oracle.annotate(ids, failure)
    assert result.labels == ["domino"] and oracle.clicks == 1 and result.negatives == []
    assert store.image(ids[0])["unboxed_labels"] == ["mug", "sponge"] and store.image(ids[1])["state"] == "pending"
    place = types.SimpleNamespace(task="place", images=[types.SimpleNamespace(stamp=3.0)])
    (bin_view,) = store.add_failure([image], "place", "no bin", stamp=3.0, robot_pose=np.eye(4), detector_version=1)
    assert (await oracle.annotate([bin_view], place)).labels == ["bin"]
    untold = OracleAnnotator(TfodStore(tmp_path / "other"), Sim(), load_config())
    other_ids = untold.store.add_failure([image], "servo", "lost", stamp=1.0, robot_pose=np.eye(4), detector_version=1)
    assert (await untold.annotate(other_ids, failure)).boxes == 3       # not told: every object is the task's


def test_each_failure_image_is_trained_as_annotated_for_its_tasks_objects_only(tmp_path):
    """A Servo image has its pick objects boxed and a Place image its bin: the bin beside the mug in
    the Servo view, and the mug in a Place view without the bin, are not known background."""
    import numpy as np

    from app.annotators import training_examples, with_label_scope

    cfg = load_config()
    store = TfodStore(tmp_path / "store")
    image = np.zeros((48, 64, 3), np.uint8)
    (servo,) = store.add_failure([image], "servo", "mug lost", stamp=1.0, robot_pose=np.eye(4))
    place_boxed, place_empty = store.add_failure([image, image], "place", "no bin", stamp=2.0, robot_pose=np.eye(4))
    store.add_classes(["mug", "sponge", "bin"])
    store.annotate(servo, [(4, 4, 20, 20, "mug")])
    store.annotate(place_boxed, [(30, 4, 60, 40, "bin")])
    store.mark_negative(place_empty)
    examples = store.examples().coco
    coco = with_label_scope(examples, cfg.place)
    ids = {c["name"]: c["id"] for c in coco["categories"]}
    neg = {i["id"]: sorted(i["neg_category_ids"]) for i in coco["images"]}
    assert neg == {servo: [ids["sponge"]], place_boxed: [], place_empty: [ids["bin"]]}
    plain = {**examples, "images": [{k: v for k, v in i.items() if k != "task"} for i in examples["images"]]}
    assert all("neg_category_ids" not in i for i in with_label_scope(plain, cfg.place)["images"])
    # the mission fits on it only with detector.label_scope on (off by default: see config.yaml)
    assert training_examples(examples, cfg) is examples
    scoped_cfg = load_config(None, ["detector.label_scope=true"])
    assert training_examples(examples, scoped_cfg) == coco


class ScriptedOutcomes(AsyncTask):
    """A Find whose runs end as scripted: 'timeout' raises the driver's TimeoutError, 'ok' succeeds."""

    task_name = "find"

    def __init__(self, outcomes: list[str]):
        super().__init__("Find")
        self.outcomes, self.runs = list(outcomes), 0

    async def run(self) -> None:
        outcome = self.outcomes[min(self.runs, len(self.outcomes) - 1)]
        self.runs += 1
        if outcome == "timeout":
            raise TimeoutError("move_base_relative: 1.110 m / 0.000 rad short of the goal after 30 s")


class StoppedDriver:
    async def stop(self) -> None:
        pass


async def test_a_robot_stuck_on_the_same_error_ends_the_mission_and_a_done_pass_resets_the_count():
    """The base pressed against the bin timed out Find's drive home on every pass; the loop retried
    it for ever (a robot error is not the object's fault, so it never counted)."""
    init_blackboard()
    find = ScriptedOutcomes(["timeout"] * 4 + ["ok"] + ["timeout"] * 20)
    root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[find]), max_errors_in_row=5)
    tree = py_trees.trees.BehaviourTree(root)
    tree.setup(services=MissionServices(cfg=load_config(), driver=StoppedDriver(), perception=None, learner=None))
    await tick_until(tree, lambda: root.status == Status.FAILURE, timeout=10.0, period=0.005)
    assert find.runs == 10 and root.picked == 1 and root.errors_in_row == 5   # 4 errors, a done pass, 5 errors


async def test_find_failing_on_the_same_boxes_gives_them_up_and_the_mission_ends(robot):
    """A clutter run annotated one view of a toy cube against the bin every 19 s for ever."""
    cfg = load_config()
    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        find = ScriptedTask("Find", "find", fail_times=99)
        root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
            TfodOnFailure("find", find)]), max_attempts=3)
        learner = SameBoxesLearner(["toy_cube"])
        tree = py_trees.trees.BehaviourTree(root)
        tree.setup(services=MissionServices(cfg=cfg, driver=driver, perception=None, learner=learner))
        await tick_until(tree, lambda: root.status == Status.SUCCESS, timeout=20.0, period=0.01)
        skip = py_trees.blackboard.Blackboard.storage[f"{keys.NAMESPACE}/{keys.SKIP_LABELS}"]
        assert skip == {"toy_cube": "never found"}
        assert learner.updates == 4 and find.runs == 4     # 3 alike, given up; the 4th boxes only that: clear


class FindsInTurn(ScriptedTask):
    """A Find that succeeds on `labels` in turn, one per pass (the mission's current object)."""

    def __init__(self, labels):
        super().__init__("Find", "find", fail_times=0)
        self.labels = labels

    async def run(self):
        await super().run()
        self.mission_log.current = self.labels[(self.runs - 1) % len(self.labels)]


async def passes_until_skipped(robot, labels, task: str):
    """Passes of Find (`labels` in turn) then TFOD(`task`) whose task always fails, each failure an update,
    until every label is skipped; (the skipped labels with why, the learner, the failing leaf)."""
    cfg = load_config()
    init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        failing = ScriptedTask(task.capitalize(), task, fail_times=99)
        root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
            FindsInTurn(labels), TfodOnFailure(task, failing)]), max_updates_in_row=3)
        learner = SameBoxesLearner(list(labels))
        tree = py_trees.trees.BehaviourTree(root)
        tree.setup(services=MissionServices(cfg=cfg, driver=driver, perception=None, learner=learner))
        storage = py_trees.blackboard.Blackboard.storage
        skip_key = f"{keys.NAMESPACE}/{keys.SKIP_LABELS}"
        await tick_until(tree, lambda: len(storage.get(skip_key) or {}) == len(labels), timeout=20.0, period=0.01)
        tree.interrupt()
    return storage[skip_key], learner, failing


async def test_an_object_annotated_again_and_again_for_one_task_is_given_up(robot):
    """A clutter run: Servo lost the domino eleven times, each loss annotated (6-7 clicks) and refitted."""
    skipped, learner, servo = await passes_until_skipped(robot, ("domino",), "servo")
    assert skipped == {"domino": "3 servo updates without progress"}
    assert learner.updates == 3 and servo.runs == 3


async def test_updates_on_one_object_count_in_a_row_when_other_objects_passes_come_between(robot):
    """A clutter run: the rock's five Grasp updates came between other objects' passes, and the row
    started again at every other object."""
    skipped, learner, _ = await passes_until_skipped(robot, ("rock", "domino"), "grasp")
    assert skipped == {"rock": "3 grasp updates without progress", "domino": "3 grasp updates without progress"}
    assert learner.updates == 6


class FindsTodo(ScriptedTask):
    """A Find that finds the first of `labels` not skipped (done or given up), and fails its criterion F
    when there is none (the learner then reports the scene clear)."""

    def __init__(self, labels):
        super().__init__("Find", "find", fail_times=0)
        self.labels = labels

    async def run(self):
        skipped = py_trees.blackboard.Blackboard.storage.get(f"{keys.NAMESPACE}/{keys.SKIP_LABELS}") or {}
        todo = [label for label in self.labels if label not in skipped]
        if not todo:
            self.fail_times = self.runs + 1             # fail this run: nothing left to find
        await super().run()
        self.mission_log.current = todo[0]


async def tidy_up_with_a_grasp_failing(robot, grasp_failures: int, revisit: bool):
    """Find (rock, then sponge) and a Grasp failing the rock's first `grasp_failures` runs, each an update,
    under the mission loop until the scene is clear; (the loop, the skipped labels, the Grasp)."""
    cfg = load_config()
    mission_log = init_blackboard()
    async with ZenohDriver(cfg.robot, cfg.zenoh, robot) as driver:
        grasp = ScriptedTask("Grasp", "grasp", fail_times=grasp_failures)
        root = MissionLoop(py_trees.composites.Sequence("Pass", memory=True, children=[
            TfodOnFailure("find", FindsTodo(["rock", "sponge"])), TfodOnFailure("grasp", grasp)]),
            max_updates_in_row=3, revisit_skipped=revisit)
        tree = py_trees.trees.BehaviourTree(root)
        tree.setup(services=MissionServices(cfg=cfg, driver=driver, perception=None,
                                            learner=SameBoxesLearner(["rock", "sponge"])))
        await tick_until(tree, lambda: root.status == Status.SUCCESS, timeout=20.0, period=0.01)
    assert all(rec.as_report()["revisited"] == rec.revisited for rec in mission_log.objects.values())   # reported
    return root, py_trees.blackboard.Blackboard.storage[f"{keys.NAMESPACE}/{keys.SKIP_LABELS}"], grasp


async def test_an_object_skipped_for_its_updates_is_tried_once_more_when_the_scene_is_clear(robot):
    # three Grasp updates skip the rock; the sponge is done; the rock's second round, on the detector
    # every later update left, is held: the mission ends with both done
    root, skipped, grasp = await tidy_up_with_a_grasp_failing(robot, grasp_failures=3, revisit=True)
    assert skipped == {"rock": "done", "sponge": "done"} and root.revisited == {"rock"}
    assert grasp.runs == 5 and grasp.successes == 2
    root, skipped, grasp = await tidy_up_with_a_grasp_failing(robot, grasp_failures=3, revisit=False)
    assert skipped == {"rock": "3 grasp updates without progress", "sponge": "done"} and grasp.runs == 4


async def test_an_object_skipped_again_in_its_second_round_stays_skipped(robot):
    # a Grasp that never holds anything: both are skipped, tried once more each, skipped for good
    root, skipped, grasp = await tidy_up_with_a_grasp_failing(robot, grasp_failures=99, revisit=True)
    assert skipped == {"rock": "3 grasp updates without progress", "sponge": "3 grasp updates without progress"}
    assert root.revisited == {"rock", "sponge"} and grasp.runs == 2 * (3 + 3) and grasp.successes == 0
