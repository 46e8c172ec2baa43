"""End to end in headless Chromium (Debian's, driven by Playwright): a person's mouse and keys on the page.

Loads the queue, draws a box with mouse events, moves and resizes it, deletes a stray one, picks a
typed class, submits with Enter (store and retrain job change), marks the next image negative with
`n`, and shows the live monitor. Set CLICKBOT_SCREENSHOTS=docs to refresh docs/*.png.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np
import py_trees
from helpers import GatedFit

from app.annotation_server import start_server
from app.tfod_store import TfodStore
from app.trainer import Trainer

ROOT = Path(__file__).resolve().parent.parent
TFOD = ROOT.parent / "shared" / "data" / "tfod"


def _failure_images() -> list[np.ndarray]:
    """Two hand-camera images: TFOD power-drill frames when the shared data is there, else drawn ones."""
    names = [TFOD / "images/fewshot/powerdrillmp/00000.png", TFOD / "images/fewshot/powerdrillmp/00001.png"]
    if all(p.is_file() for p in names):
        return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in names]
    out = []
    for k in range(2):
        img = np.full((480, 640, 3), 200, np.uint8)
        cv2.rectangle(img, (300 + 20 * k, 30), (430, 120), (200, 40, 40), -1)
        out.append(img)
    return out


def _shots_dir(tmp_path: Path) -> Path:
    target = os.environ.get("CLICKBOT_SCREENSHOTS")
    return (ROOT / target) if target else tmp_path


def _wait(cond, timeout=10.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


class SlowFit(GatedFit):
    """Fit that takes ~3 s so the page (polling every second) shows the running state; writes a checkpoint."""

    def __init__(self):
        super().__init__(gate=False)
        self.release.set()

    def __call__(self, coco, image_root, checkpoint_dir, progress, cancel):
        for k in range(15):
            progress(k / 15)
            time.sleep(0.2)
        return super().__call__(coco, image_root, checkpoint_dir, progress, cancel)


def test_draw_submit_negative_and_monitor_in_chromium(tmp_path, browser_page):
    page = browser_page
    store = TfodStore(tmp_path / "store")
    # two failures of one image each: the refit starts when a failure's last image is judged
    ids = [store.add_failure([image], "find", "no detection in 8 poses", 31.2 + k,
                             robot_pose=np.eye(4), detector_version=0)[0]
           for k, image in enumerate(_failure_images())]
    fit = SlowFit()
    trainer = Trainer(store, tmp_path / "ckpt", fit)
    server = start_server(store, port=0, trainer=trainer)
    shots = _shots_dir(tmp_path)
    shots.mkdir(parents=True, exist_ok=True)
    try:
        page.goto(server.url)
        page.wait_for_selector(f"#queue li[data-id='{ids[1]}']")
        page.wait_for_function(f"document.getElementById('image-info').dataset.imageId === '{ids[0]}'")
        assert "no detection in 8 poses" in page.inner_text("#queue")
        scale = page.evaluate("window.annotator.scale")
        box = page.locator("#canvas").bounding_box()

        def at(x, y):  # image px -> viewport px
            return box["x"] + x * scale, box["y"] + y * scale

        def drag(p0, p1):
            page.mouse.move(*at(*p0))
            page.mouse.down()
            page.mouse.move(*at(*p1), steps=6)
            page.mouse.up()

        page.fill("#class-input", "power drill")      # a typed new class
        page.press("#class-input", "Enter")
        drag((298, 13), (420, 110))                   # draw, a little off
        drag((350, 60), (360, 70))                    # move it by (+10, +10)
        drag((430, 120), (434, 123))                  # resize its bottom-right corner
        drag((20, 300), (80, 360))                    # a stray box...
        page.fill("#class-input", "bowl")
        page.press("#class-input", "Enter")           # ...relabelled as a second typed class...
        assert page.evaluate("window.annotator.boxes[1].label") == "bowl"
        assert page.locator(".class-key").all_inner_texts() == ["1 power drill", "2 bowl"]
        page.keyboard.press("1")                      # ...digit 1 picks the first class again...
        assert page.evaluate("window.annotator.boxes[1].label") == "power drill"
        page.keyboard.press("Delete")                 # ...and deleted (it is selected)
        boxes = page.evaluate("window.annotator.boxes")
        assert len(boxes) == 1 and boxes[0]["label"] == "power drill"
        b = boxes[0]
        assert abs(b["x1"] - 308) < 2 and abs(b["y1"] - 23) < 2 and abs(b["x2"] - 434) < 2 and abs(b["y2"] - 123) < 2
        page.screenshot(path=str(shots / "annotation_page.png"))

        page.keyboard.press("Enter")                  # submit
        _wait(lambda: store.image(ids[0])["state"] == "annotated", what="the store to record the boxes")
        (saved,) = store.boxes(ids[0])
        assert saved.label == "power drill" and abs(saved.x1 - 308) < 2 and abs(saved.y2 - 123) < 2
        assert store.classes == ["power drill"] and store.counters()["clicks"] == 1
        assert store.image(ids[0])["seconds"] > 0 and saved.seconds is not None and saved.seconds > 0
        page.wait_for_function("document.getElementById('progress-state').textContent.startsWith('running')")
        page.wait_for_function("document.getElementById('progress-state').textContent.startsWith('done')",
                               timeout=15000)
        assert trainer.progress()["checkpoint_version"] == 1 and fit.calls == [1]
        assert page.evaluate("document.getElementById('progress').value") == 1

        page.wait_for_function(f"document.getElementById('image-info').dataset.imageId === '{ids[1]}'")
        page.locator("#canvas").focus()
        page.keyboard.press("n")                      # true negative
        _wait(lambda: store.image(ids[1])["state"] == "negative", what="the negative")
        page.wait_for_function("document.getElementById('pending-count').textContent === '0'")
        trainer.wait(15)
        assert fit.calls == [1, 2]                    # the negative joined E and triggered a refit
        assert "clicks: 1" in page.inner_text("#counters")

        # live monitor, fed in-process by the mission's publish API
        root = py_trees.composites.Sequence("Tidy up", memory=True, children=[
            py_trees.behaviours.Success("Find power drill"), py_trees.behaviours.Running("Servo"),
            py_trees.behaviours.Dummy("Depth"), py_trees.behaviours.Dummy("Grasp"), py_trees.behaviours.Dummy("Place")])
        root.tick_once()
        frame = store.read_image(ids[0])
        server.monitor.update(tree=root, frame=frame, detections=[(308, 23, 434, 123, "power drill", 0.96)],
                              counters={"picks": 0, "objects": 1})
        page.goto(server.url + "monitor")
        page.wait_for_selector("li[data-name='Servo'][data-status='RUNNING']")
        page.wait_for_selector("li[data-name='Find power drill'][data-status='SUCCESS']")
        page.wait_for_function("document.getElementById('frame').naturalWidth === 640")
        assert "power drill 0.96" in page.inner_text("#detections")
        assert "picks: 0" in page.inner_text("#counters")
        page.screenshot(path=str(shots / "monitor.png"), full_page=True)
    finally:
        server.stop()
        trainer.close()


def test_queue_and_class_keys_stay_put_between_polls_so_clicks_land(tmp_path, browser_page):
    """The page polls the server every second. It used to rebuild the queue and the class keys on
    every poll: a click whose mousedown and mouseup straddled a rebuild was lost, and a person's next
    box went to the image still shown (seen annotating a live mission)."""
    page = browser_page
    store = TfodStore(tmp_path / "store")
    ids = store.add_failure(_failure_images(), "find", "no detection in all 2 find images", 5.0,
                            robot_pose=np.eye(4), detector_version=0)
    store.annotate(ids[0], [(10, 10, 60, 60, "mug")])         # a known class, so a class key shows
    ids = ids[1:] + store.add_failure(_failure_images(), "servo", "mug not detected", 9.0,
                                      robot_pose=np.eye(4), detector_version=1)
    server = start_server(store, port=0)
    try:
        page.goto(server.url)
        page.wait_for_function(f"document.getElementById('image-info').dataset.imageId === '{ids[0]}'")
        item, key = page.locator(f"#queue li[data-id='{ids[2]}']"), page.locator(".class-key").first
        handles = [item.element_handle(), key.element_handle()]
        page.wait_for_timeout(2500)                                # two polls of an unchanged state
        assert [h.evaluate("e => e.isConnected") for h in handles] == [True, True]
        item.click(timeout=3000)                                   # Playwright waits for a stable element
        page.wait_for_function(f"document.getElementById('image-info').dataset.imageId === '{ids[2]}'")
        assert "current" in item.get_attribute("class")
    finally:
        server.stop()
