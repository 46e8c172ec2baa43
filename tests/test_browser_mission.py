"""A mission annotated through the page: what a live `--annotator web` run needs from the page.

Fast tests (default suite) pin the problems a person met annotating a real mission in the browser:

- a Find failure saves n views; judged one by one, each negative used to start a refit on E
  without the new box, and the mission returned on the first boxed view while the person was
  still marking the rest, so one update cost two or three fits. Now the server starts the refit
  when the failure's last image is judged, and HumanAnnotator waits for the whole failure (or for
  the person to stop changing it for `settle_s` once a box is there);
- a box drawn near the far corner of the canvas landed ~2 px up-left of the mouse (the canvas
  border was counted as image);
- the monitor showed the store's counters twice (the mission passes them along with its picks);
- the page said "retrain idle" right after a submit that had started one;
- judging a Find failure meant clicking through its n views one at a time to find the one that
  shows the object: the page now shows all of the failure's views as thumbnails.

The slow test runs `clickbot run tidy-up --annotator web` on a one-object scene and answers every
queue item in headless Chromium with mouse and keys. Its "person" takes the boxes from the
simulator's ground truth for the failure image's stamp (drivers/sim_services.py, as the oracle
annotator does; test code only, the mission never sees it), marks views without the object as
negatives and checks what matters end to end: the queue item comes from the mission's failure
with its task and reason, the store gains the box, a refit runs and the mission's detector version
rises, and the report's clicks are the boxes drawn.
"""
from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from fastapi.testclient import TestClient
from helpers import GatedFit

from app.annotation_server import create_app, start_server
from app.annotators import HumanAnnotator
from app.tfod_store import TfodStore
from app.trainer import Trainer

ROOT = Path(__file__).resolve().parent.parent


def _views(n: int, shade: int = 90) -> list[np.ndarray]:
    return [np.full((120, 160, 3), shade + 10 * k, np.uint8) for k in range(n)]


def _find_failure(store: TfodStore, n: int = 4, stamp: float = 12.0) -> list[int]:
    return store.add_failure(_views(n), "find", f"no detection in all {n} find images", stamp,
                             robot_pose=np.eye(4), detector_version=1)


def _box(label="marker"):
    return {"boxes": [{"x1": 10, "y1": 12, "x2": 60, "y2": 50, "label": label, "seconds": 4.0}]}


def test_a_failure_judged_image_by_image_starts_one_refit(tmp_path):
    store = TfodStore(tmp_path / "store")
    (first,) = store.add_failure(_views(1), "find", "no detection in all 1 find images", 3.0)
    store.annotate(first, [(5, 5, 40, 40, "marker")])          # E already has a box: a negative is worth a fit
    fit = GatedFit(gate=False)
    fit.release.set()
    with Trainer(store, tmp_path / "ckpt", fit) as trainer:
        client = TestClient(create_app(store, trainer))
        ids = _find_failure(store)
        pending = client.get("/api/state").json()["pending"]
        assert [(p["id"], p["failure"]["index"], p["failure"]["count"]) for p in pending] == \
            [(ids[k], k + 1, 4) for k in range(4)]
        assert all(p["failure"]["first"] == ids[0] for p in pending)
        for k in (1, 2):
            r = client.post(f"/api/negative/{ids[k]}", json={"seconds": 1.0}).json()
            assert ids[0] in r["trainer"]["waiting_for"] and ids[3] in r["trainer"]["waiting_for"]
        r = client.post(f"/api/annotate/{ids[0]}", json=_box()).json()
        assert r["trainer"]["waiting_for"] == [ids[3]]
        time.sleep(0.2)
        assert fit.calls == [] and not trainer.busy               # nothing fitted while the person judges
        r = client.post(f"/api/negative/{ids[3]}", json={"seconds": 1.0}).json()
        assert "waiting_for" not in r["trainer"] and r["trainer"]["queued"]
        trainer.wait(10)
        assert fit.calls == [5]                                    # ONE fit, on all of E: 1 + 4 images
        assert client.get("/api/state").json()["pending"] == []


async def test_human_annotator_waits_for_the_whole_failure_or_a_settled_person(tmp_path):
    store = TfodStore(tmp_path / "store")
    failure = SimpleNamespace(task="find")
    ids = _find_failure(store, 3)
    person = HumanAnnotator(store, poll_s=0.02, settle_s=30.0)
    task = asyncio.create_task(person.annotate(ids, failure))
    store.annotate(ids[1], [(10, 10, 50, 50, "marker")])
    await asyncio.sleep(0.3)
    assert not task.done()                       # a boxed view alone does not end the update ...
    store.mark_negative(ids[0])
    store.mark_negative(ids[2])
    result = await asyncio.wait_for(task, 5)     # ... the last judged view does
    assert result.annotated == [ids[1]] and result.negatives == [ids[0], ids[2]] and result.boxes == 1

    ids = _find_failure(store, 3, stamp=40.0)
    person = HumanAnnotator(store, poll_s=0.02, settle_s=0.4)
    t0 = time.monotonic()
    task = asyncio.create_task(person.annotate(ids, failure))
    await asyncio.sleep(0.1)
    store.annotate(ids[0], [(10, 10, 50, 50, "marker")])       # boxed one view, left the rest pending
    result = await asyncio.wait_for(task, 5)
    assert result.annotated == [ids[0]] and result.negatives == [] and time.monotonic() - t0 >= 0.45
    assert [store.image(i)["state"] for i in ids[1:]] == ["pending", "pending"]

    ids = _find_failure(store, 2, stamp=60.0)    # nothing annotated: no settling, waits for the person
    person = HumanAnnotator(store, poll_s=0.02, settle_s=0.1, timeout_s=0.5)
    with pytest.raises(asyncio.TimeoutError):
        await person.annotate(ids, failure)


# ---------------------------------------------------------------------------------------------
# in Chromium

class Hands:
    """A person's mouse on the annotation page, in image pixels of the shown image."""

    def __init__(self, page):
        self.page = page

    def current(self):
        return self.page.evaluate("window.annotator.current ? window.annotator.current.id : null")

    def wait_image(self, image_id=None, timeout=10.0):
        cond = ("window.annotator.current !== null" if image_id is None else
                f"window.annotator.current && window.annotator.current.id === {int(image_id)}")
        self.page.wait_for_function(cond, timeout=timeout * 1000)
        return self.current()

    def at(self, x, y):
        """Image px -> viewport px: the canvas's content box (inside its border) shows the image."""
        scale = self.page.evaluate("window.annotator.scale")
        box = self.page.locator("#canvas").bounding_box()
        border = self.page.evaluate("[document.getElementById('canvas').clientLeft, "
                                    "document.getElementById('canvas').clientTop]")
        return box["x"] + border[0] + x * scale, box["y"] + border[1] + y * scale

    def draw(self, x1, y1, x2, y2):
        self.page.mouse.move(*self.at(x1, y1))
        self.page.mouse.down()
        self.page.mouse.move(*self.at(x2, y2), steps=8)
        self.page.mouse.up()

    def label(self, name):
        self.page.fill("#class-input", name)
        self.page.press("#class-input", "Enter")

    def key(self, key):
        self.page.locator("#canvas").focus()
        self.page.keyboard.press(key)


def test_page_boxes_land_under_the_mouse_one_refit_per_failure_and_plain_monitor(tmp_path, browser):
    import py_trees

    store = TfodStore(tmp_path / "store")
    images = [np.full((480, 640, 3), 200, np.uint8) for _ in range(2)]
    ids = store.add_failure(images, "find", "no detection in all 2 find images", 9.5, detector_version=0)
    fit = GatedFit(gate=False)
    fit.release.set()
    trainer = Trainer(store, tmp_path / "ckpt", fit)
    server = start_server(store, port=0, trainer=trainer)
    page, hands = browser.page, Hands(browser.page)
    try:
        page.goto(server.url)
        hands.wait_image(ids[0])
        assert "image 1 of 2 of this failure" in page.inner_text("#image-info")
        assert "(2/2)" in page.inner_text(f"#queue li[data-id='{ids[1]}']")
        figures = page.locator("#failure-views figure")            # all views of the failure, side by side
        assert figures.count() == 2 and "current" in figures.nth(0).get_attribute("class")
        page.click(f"#failure-views figure[data-id='{ids[1]}']")   # a thumbnail opens that view ...
        hands.wait_image(ids[1])
        page.click(f"#failure-views figure[data-id='{ids[0]}']")   # ... and back
        hands.wait_image(ids[0])
        hands.label("marker")
        hands.draw(560, 400, 636, 476)                    # far corner: the border error is largest here
        (b,) = page.evaluate("window.annotator.boxes")
        assert [round(abs(v - w), 2) <= 0.5 for v, w in zip((b["x1"], b["y1"], b["x2"], b["y2"]),
                                                            (560, 400, 636, 476))] == [True] * 4, b
        hands.key("Enter")
        page.wait_for_function("document.getElementById('message').textContent.includes('Saved')")
        msg = page.inner_text("#message")
        assert f"retrain starts once the failure's other image (#{ids[1]}) is done" in msg, msg
        assert fit.calls == [] and store.image(ids[0])["state"] == "annotated"
        hands.wait_image(ids[1])
        page.wait_for_selector(f"#failure-views figure.judged[data-id='{ids[0]}']")
        hands.key("n")
        page.wait_for_function("document.getElementById('message').textContent.includes('negative')")
        assert "retrain started" in page.inner_text("#message") or "retrain running" in page.inner_text("#message")
        trainer.wait(10)
        assert fit.calls == [2]
        page.wait_for_function("!('imageId' in document.getElementById('image-info').dataset)")
        saved = store.boxes(ids[0])[0]
        assert abs(saved.x2 - 636) <= 0.5 and abs(saved.y2 - 476) <= 0.5

        # an image judged elsewhere (another page) leaves this page instead of taking boxes meant for it
        more = store.add_failure(images, "servo", "lost the object for 20 steps", 20.0, detector_version=1)
        hands.wait_image(more[0])
        hands.draw(100, 100, 200, 200)                     # the person starts on it ...
        store.mark_negative(more[0])                       # ... while someone else judges it
        hands.wait_image(more[1], timeout=5)
        assert "no longer pending" in page.inner_text("#message") and page.evaluate("window.annotator.boxes") == []
        store.mark_negative(more[1])
        trainer.wait(10)

        root = py_trees.composites.Sequence("TidyUp", memory=True, children=[py_trees.behaviours.Running("Find")])
        root.tick_once()
        server.monitor.update(tree=root, frame=images[0], detections=[],
                              counters={**store.counters(), "picks": 0})     # what the mission passes
        page.goto(server.url + "monitor")
        page.wait_for_selector("li[data-name='Find'][data-status='RUNNING']")
        page.wait_for_function("document.getElementById('frame').naturalWidth === 640")
        counters = page.locator("#counters [data-counter]").evaluate_all("ns => ns.map(n => n.dataset.counter)")
        assert sorted(counters) == ["TFOD queue (images to annotate)", "annotation s", "clicks",
                                    "examples (boxed + negative)", "picks"], counters
        assert "{" not in page.inner_text("#counters")
        assert page.inner_text("#detections-head") == "no detection on this frame"
        page.wait_for_function("document.getElementById('progress-state').textContent === 'done'")
        assert "checkpoint v" in page.inner_text("#progress-detail")
    finally:
        server.stop()
        trainer.close()


# ---------------------------------------------------------------------------------------------
# slow: a whole mission, annotated in the browser


class GroundTruthCache:
    """Test-side ground truth of the hand frames, as the oracle annotator keeps it.

    The simulator keeps the ground truth of its last few seconds of frames only, and a Find
    failure's first view is older than that by the time it reaches the queue. So, like the oracle
    that remembers every frame the detector sees, this polls the latest hand frame's boxes
    (drivers/sim_services.py) and answers for a failure image's stamp from the nearest sample
    while the camera held still. Test code only: the mission never sees any of it.
    """

    def __init__(self, sim, period_s: float = 0.05):
        import threading

        self.sim, self.period_s = sim, period_s
        self.frames: dict[float, list] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.wait(self.period_s):
            try:
                fb = self.sim.boxes(None, "hand")
            except Exception:
                continue
            with self._lock:
                self.frames.setdefault(round(fb.stamp, 6), list(fb.boxes))

    def at(self, stamp: float, tolerance_s: float = 0.3) -> list | None:
        try:                                       # still in the simulator's own history: exact
            return list(self.sim.boxes(stamp, "hand").boxes)
        except Exception:
            pass
        with self._lock:
            if not self.frames:
                return None
            near = min(self.frames, key=lambda s: abs(s - stamp))
            return self.frames[near] if abs(near - stamp) <= tolerance_s else None

    def close(self):
        self._stop.set()
        self._thread.join(5)


def _mission_command(tmp_path: Path, port: int, max_seconds: int) -> list[str]:
    sets = ["mission.sim_mode=lockstep", "mission.sim_keep_targets=1", "mission.fit_recipe=fast",
            "find.n_poses=4", "vs_learning.max_updates=8", "robot.frame_timeout_s=15",
            f"mission.lplus_file={tmp_path / 'lplus.npy'}", f"mission.swap_file={tmp_path / 'swap.json'}",
            f"annotation.port={port}"]
    return [sys.executable, "-m", "app.cli", *sum((["--set", s] for s in sets), []), "run", "tidy-up",
            "--scene", "vosvs", "--seed", "2", "--annotator", "web", "--store", str(tmp_path / "store"),
            "--report", str(tmp_path / "report.json"), "--max-seconds", str(max_seconds)]


@pytest.mark.slow
def test_tidy_up_mission_annotated_by_a_person_in_chromium(tmp_path, browser):
    """`clickbot run tidy-up --annotator web` (vosvs seed 2: one mug on a 125 mm support, 4 Find views)
    with every failure answered on the page: the boxes a person would draw come from the
    simulator's ground truth (GroundTruthCache, test code only), drawn with the mouse, labelled by
    typing, submitted with Enter; views without a task object are marked negative with `n`."""
    import re
    import threading

    from app.config import load_config
    from app.evaluation.oracle import OracleAnnotator
    from app.evaluation.sim_services import SimServices
    from drivers.sim_process import free_port

    cfg = load_config()
    port = free_port()
    proc = subprocess.Popen(_mission_command(tmp_path, port, max_seconds=420), cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    page, hands = browser.page, Hands(browser.page)
    sim = truth = None
    judge = None
    seen: list[dict] = []                   # queue items as the page showed them
    drawn: dict[int, list] = {}             # image id -> boxes drawn (x1, y1, x2, y2, label)
    negatives: list[int] = []
    try:
        deadline = time.monotonic() + 120
        endpoint = None
        while endpoint is None:             # the mission starts its own simulator on a free port
            assert proc.poll() is None, "".join(lines)[-3000:]
            assert time.monotonic() < deadline, "mission did not start its simulator"
            m = re.search(r"started the simulator \(.*\) on (tcp/\S+)", "".join(lines))
            endpoint = m.group(1) if m else None
            time.sleep(0.2)
        sim = SimServices(cfg.robot, cfg.zenoh, endpoint=endpoint)
        truth = GroundTruthCache(sim)
        judge = OracleAnnotator(None, sim, cfg)          # only its rule for which boxes are task objects
        while True:
            try:
                page.goto(f"http://127.0.0.1:{port}/")
                break
            except Exception:
                assert proc.poll() is None, "".join(lines)[-3000:]
                time.sleep(1)

        while proc.poll() is None:
            try:
                hands.wait_image(timeout=2)
            except Exception:
                continue
            item = page.evaluate("window.annotator.current")
            if item["id"] in drawn or item["id"] in negatives:
                time.sleep(0.2)
                continue
            seen.append(item)
            stamps = item["extra"].get("stamps") or [item["stamp"]]
            stamp = stamps[item["failure"]["index"] - 1] if len(stamps) == item["failure"]["count"] else item["stamp"]
            gt = truth.at(stamp)
            assert gt is not None, f"no ground truth near stamp {stamp} for image {item['id']}"
            boxes = judge._task_boxes(gt, item["task"])
            if not boxes:
                hands.key("n")
                negatives.append(item["id"])
            else:
                for x1, y1, x2, y2, label in boxes:
                    hands.key("Escape")          # deselect: a typed class applies to the selected box
                    hands.label(label)
                    hands.draw(x1, y1, x2, y2)
                on_page = page.evaluate("window.annotator.boxes")
                assert [b["label"] for b in on_page] == [b[4] for b in boxes]
                hands.key("Enter")
                drawn[item["id"]] = boxes
            page.wait_for_function(f"!window.annotator.current || window.annotator.current.id !== {item['id']}",
                                   timeout=10000)
        out = "".join(lines)
        assert proc.returncode == 0, out[-4000:]
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)           # Ctrl-C: the mission stops the robot, writes its report
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
        if truth is not None:
            truth.close()
        if sim is not None:
            sim.close()

    store = TfodStore(tmp_path / "store")
    report = json.loads((tmp_path / "report.json").read_text())
    summary = {k: report.get(k) for k in ("objects", "updates", "clicks", "stopped", "wall_seconds", "detector_fits")}
    first = seen[0]                                      # the queue item came from the mission's first failure
    assert first["task"] == "find" and first["reason"].startswith("no detection") and first["detector_version"] == 0
    update = report["updates"][0]
    assert first["id"] in update["image_ids"]
    assert update["task"] == first["task"] and update["reason"] == first["reason"]
    assert drawn, f"no task object in any failure image: {seen}"
    for image_id, boxes in drawn.items():                # the store holds what was drawn, to the pixel
        saved = store.boxes(image_id)
        assert [b.label for b in saved] == [b[4] for b in boxes]
        for s, b in zip(saved, boxes):
            assert max(abs(s.x1 - b[0]), abs(s.y1 - b[1]), abs(s.x2 - b[2]), abs(s.y2 - b[3])) <= 1.0, (s, b)
        assert store.image(image_id)["state"] == "annotated" and all(x.seconds and x.seconds > 0 for x in saved)
    assert all(store.image(i)["state"] == "negative" for i in negatives)
    refits = [u for u in report["updates"] if u["refitted"]]
    assert refits and refits[0]["detector_version"] >= 1, summary            # a refit ran, the mission took it
    assert report["detector_fits"] and report["detector_fits"][0]["version"] == 1
    assert max(i["detector_version"] for i in seen) >= 1 or len(report["updates"]) == 1, summary
    # one refit per update: the person judged a failure image by image, the trainer fitted once
    assert len(report["detector_fits"]) <= len(refits) + 1, summary
    n_boxes = sum(len(b) for b in drawn.values())
    assert report["clicks"] == n_boxes == store.counters()["clicks"], summary
    assert report["annotation_seconds"] == pytest.approx(store.counters()["annotation_seconds"])
    assert report["annotator"] == "web" and store.verify() == []
