"""TFOD store: failures in, annotations validated, E out, consistent after a kill -9 mid-write."""
from __future__ import annotations

import asyncio
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from app.tfod_store import InvalidBox, StoreError, TfodStore, UnknownClass, UnknownImage

ROOT = Path(__file__).resolve().parent.parent


def _image(seed=0, w=64, h=48):
    return np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)


def test_failure_annotate_negative_examples_and_counters(tmp_path):
    store = TfodStore(tmp_path / "s")
    img = _image()
    ids = store.add_failure([img, _image(1)], task="find", reason="no detection in 8 poses", stamp=12.5,
                            robot_pose=np.eye(4), detector_version=3)
    assert ids == [1, 2]
    pend = store.pending()
    assert [p["id"] for p in pend] == ids
    assert pend[0]["task"] == "find" and pend[0]["reason"].startswith("no detection")
    assert pend[0]["robot_pose"] == np.eye(4).tolist() and pend[0]["detector_version"] == 3
    assert np.array_equal(store.read_image(1), img)          # lossless PNG, RGB order kept
    v = store.version
    store.annotate(1, [(10, 5, 30, 25, "mug"), (0, 0, 64, 48, "bowl")], seconds=11.0)
    assert store.version > v
    store.mark_negative(2)
    c = store.counters()
    assert c["clicks"] == 2 and c["annotation_seconds"] == 11.0
    assert c["examples"]["find"] == 2 and c["images"] == {"pending": 0, "annotated": 1, "negative": 1}
    assert store.classes == ["mug", "bowl"]
    coco, root = store.examples()
    assert {i["id"] for i in coco["images"]} == {1, 2}
    (mug,) = [a for a in coco["annotations"] if a["category_id"] == 1]
    assert mug["bbox"] == [10, 5, 20, 20] and mug["image_id"] == 1
    assert all((root / i["file_name"]).is_file() for i in coco["images"])
    # a second process-independent handle sees the same thing
    again = TfodStore(tmp_path / "s")
    assert again.counters() == store.counters() and again.boxes(1)[0].label == "mug"
    # default booking: 7 s per box (paper)
    (i3,) = store.add_failure(_image(2), "servo", "lost", 1.0)
    store.annotate(i3, [(1, 1, 5, 5, "mug")])
    assert store.image(i3)["seconds"] == 7.0


@pytest.mark.parametrize("boxes, error, text", [
    ([(10, 10, 10, 20, "mug")], InvalidBox, "zero"),
    ([(30, 10, 20, 20, "mug")], InvalidBox, "zero or negative"),
    ([(-1, 0, 20, 20, "mug")], InvalidBox, "outside"),
    ([(0, 0, 65, 20, "mug")], InvalidBox, "outside"),
    ([(0, 0, 10, 10, "")], InvalidBox, "label"),
    ([(0, 0, "a", 10, "mug")], InvalidBox, "box 0"),
    ([(0, 0, float("nan"), 10, "mug")], InvalidBox, "finite"),
    ([(0, 0, 10, 10, "mug"), (0, 0, 10, 10, "teapot")], UnknownClass, "teapot"),
    ([], InvalidBox, "mark_negative"),
])
def test_bad_annotations_are_refused_without_change(tmp_path, boxes, error, text):
    store = TfodStore(tmp_path, allow_new_classes=False, classes=["mug"])
    (i,) = store.add_failure(_image(), "depth", "box vanished", 3.0)
    before = store.path.read_bytes()
    with pytest.raises(error, match=text):
        store.annotate(i, boxes)
    assert store.path.read_bytes() == before and store.pending()[0]["id"] == i


def test_unknown_ids_and_bad_failures(tmp_path):
    store = TfodStore(tmp_path)
    with pytest.raises(UnknownImage, match="42"):
        store.annotate(42, [(0, 0, 5, 5, "x")])
    with pytest.raises(UnknownImage):
        store.mark_negative("../etc/passwd")
    with pytest.raises(StoreError, match="task"):
        store.add_failure(_image(), "dance", "x", 0.0)
    with pytest.raises(StoreError, match="uint8"):
        store.add_failure(np.zeros((4, 4, 3), np.float32), "find", "x", 0.0)
    with pytest.raises(UnknownImage):
        store.image_path("../store.json")
    assert store.counters()["images"]["pending"] == 0


async def test_wait_for_change_does_not_block_the_loop(tmp_path):
    store = TfodStore(tmp_path)
    (i,) = store.add_failure(_image(), "grasp", "box vanished", 0.0)
    ticks = 0

    async def ticker():
        nonlocal ticks
        while True:
            ticks += 1
            await asyncio.sleep(0.01)

    async def annotate_later():
        await asyncio.sleep(0.3)
        await asyncio.to_thread(TfodStore(tmp_path).annotate, i, [(0, 0, 8, 8, "cup")])

    t = asyncio.create_task(ticker())
    asyncio.create_task(annotate_later())
    (entry,) = await store.wait_done([i], timeout=5)
    t.cancel()
    assert entry["state"] == "annotated" and ticks >= 10
    with pytest.raises(asyncio.TimeoutError):
        await store.wait_for_change(store.version, timeout=0.3)


WRITER = textwrap.dedent("""
    import sys, numpy as np
    from app.tfod_store import TfodStore
    store = TfodStore(sys.argv[1])
    rng = np.random.default_rng(int(sys.argv[2]))
    print("ready", flush=True)
    while True:
        ids = store.add_failure([rng.integers(0, 255, (120, 160, 3), dtype=np.uint8) for _ in range(2)],
                                "find", "no detection", 1.0, robot_pose=np.eye(4))
        store.annotate(ids[0], [(1, 1, 50, 40, "cup"), (60, 10, 100, 90, "bowl")])
        store.mark_negative(ids[1])
""")


@pytest.mark.parametrize("call", [
    lambda st: st.add_failure([_image()], "find", "lost", float("nan")),
    lambda st: st.add_failure([_image()], "find", "lost", 1.0, robot_pose=np.full((4, 4), np.inf)),
    lambda st: st.add_failure([_image()], "find", "lost", 1.0, extra={"score": float("nan")}),
    lambda st: st.annotate(1, [(1, 1, 9, 9, "mug")], seconds=float("inf")),
    lambda st: st.mark_negative(1, seconds=float("nan")),
])
def test_a_non_finite_number_never_enters_the_store(tmp_path, call):
    store = TfodStore(tmp_path / "s")
    store.add_failure([_image()], "find", "lost", 1.0)
    before = store.path.read_bytes()
    with pytest.raises(StoreError, match="finite|NaN"):
        call(store)
    assert store.path.read_bytes() == before and store.verify() == []
    with pytest.raises(StoreError, match="finite"):
        TfodStore(tmp_path / "t", seconds_per_box=float("inf"))


def test_verify_flags_a_non_finite_number_written_elsewhere(tmp_path):
    store = TfodStore(tmp_path / "s")
    store.add_failure([_image()], "find", "lost", 1.0)
    data = json.loads(store.path.read_text())
    data["images"][0]["seconds"] = float("inf")          # json writes Infinity, which JSON does not have
    store.path.write_text(json.dumps(data))
    assert store.verify() == ["images[0].seconds: not a finite number"]


@pytest.mark.parametrize("fail_on", ["png", "json"])
def test_a_full_disk_while_saving_a_failure_is_a_clear_error_and_changes_nothing(tmp_path, monkeypatch, fail_on):
    import errno

    import drivers.atomic_file

    store = TfodStore(tmp_path / "s")
    store.add_failure([_image()], "find", "lost", 1.0)
    before = store.path.read_bytes()
    real = drivers.atomic_file.write_atomic

    def full_disk(path, data, **kw):
        if str(path).endswith(fail_on):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(path, data, **kw)

    monkeypatch.setattr(drivers.atomic_file, "write_atomic", full_disk)
    with pytest.raises(StoreError, match="No space left on device"):
        store.add_failure([_image(1)], "servo", "lost", 2.0)
    assert store.path.read_bytes() == before and [i["id"] for i in store.images()] == [1]
    monkeypatch.undo()
    assert store.add_failure([_image(1)], "servo", "lost", 2.0) == [2] and store.verify() == []


def test_kill_minus_nine_mid_writes_leaves_a_consistent_store(tmp_path):
    """Two writer processes share the store; each is SIGKILLed at a random moment, repeatedly."""
    folder = tmp_path / "store"
    rng = np.random.default_rng(0)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for round_ in range(4):
        procs = [subprocess.Popen([sys.executable, "-c", WRITER, str(folder), str(round_ * 10 + k)],
                                  stdout=subprocess.PIPE, env=env, cwd=ROOT) for k in range(2)]
        for p in procs:
            assert p.stdout.readline().strip() == b"ready"
        time.sleep(0.3 + rng.uniform(0, 0.5))
        for p in procs:
            p.send_signal(signal.SIGKILL)
            p.wait()
            p.stdout.close()
        store = TfodStore(folder)
        assert store.verify() == []
        # an image file without its JSON entry (store.orphans()) is allowed; the reverse (verify) never
        data = json.loads(store.path.read_text())
        assert len({i["id"] for i in data["images"]}) == len(data["images"])
        assert len({a["id"] for a in data["annotations"]}) == len(data["annotations"])
    c = store.counters()
    assert sum(c["images"].values()) >= 4, c
    # still writable after the kills
    store.add_failure(_image(), "find", "after kill", 0.0)
    assert store.verify() == []


def test_coco_export_import_round_trip(tmp_path):
    store = TfodStore(tmp_path / "a")
    i1, i2 = store.add_failure([_image(0), _image(1)], "find", "none", 0.0)
    store.annotate(i1, [(2, 3, 20, 30, "drill")])
    out = store.export_to(tmp_path / "export")
    coco = json.loads(out.read_text())
    assert set(coco) >= {"images", "annotations", "categories"}
    assert set(coco["images"][0]) == {"id", "file_name", "width", "height"}
    assert coco["categories"] == [{"id": 1, "name": "drill", "supercategory": "object"}]
    # the pending image comes back annotated from an external tool (CVAT-like export)
    coco["annotations"].append({"id": 9, "image_id": i2, "category_id": 1, "bbox": [1, 1, 10, 10],
                                "area": 100, "iscrowd": 0})
    coco["images"][1]["file_name"] = "images/default/" + Path(coco["images"][1]["file_name"]).name   # CVAT
    name = Path(coco["images"][0]["file_name"]).name
    coco["images"][0]["file_name"] = "/data/upload/1/3f2a1b4c-" + name  # Label Studio
    assert store.import_coco(coco) == {"updated": 2, "added": 0, "negative": 0, "boxes": 2}
    assert store.image(i2)["state"] == "annotated"
    # a fresh store imports the export with its images
    other = TfodStore(tmp_path / "b")
    counts = other.import_coco_file(out)
    assert counts["added"] == 2 and other.counters()["clicks"] == 1
    assert np.array_equal(other.read_image(1), store.read_image(i1))
    # refused: traversal, unknown category, bad box -> nothing changes
    before = other.path.read_bytes()
    bad = json.loads(out.read_text())
    bad["images"][0]["file_name"] = "../../a/images/" + Path(bad["images"][0]["file_name"]).name + "x"
    with pytest.raises(StoreError, match="leaves"):
        other.import_coco(bad, image_root=tmp_path / "export")
    bad = json.loads(out.read_text())
    bad["annotations"][0]["category_id"] = 7
    with pytest.raises(StoreError, match="category"):
        other.import_coco(bad, image_root=tmp_path / "export")
    bad = json.loads(out.read_text())
    bad["annotations"][0]["bbox"] = [50, 40, 30, 30]
    with pytest.raises(InvalidBox, match="outside"):
        other.import_coco(bad, image_root=tmp_path / "export")
    assert other.path.read_bytes() == before


CONCURRENT = textwrap.dedent("""
    import sys, numpy as np
    from app.tfod_store import TfodStore
    store = TfodStore(sys.argv[1])
    for k in range(15):
        (i,) = store.add_failure(np.full((24, 32, 3), k, np.uint8), "servo", sys.argv[2], float(k))
        store.annotate(i, [(1, 1, 10, 10, "cup" + sys.argv[2])])
""")


def test_two_processes_writing_at_once_lose_nothing(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [subprocess.Popen([sys.executable, "-c", CONCURRENT, str(tmp_path), tag], env=env, cwd=ROOT)
             for tag in ("a", "b")]
    assert [p.wait(60) for p in procs] == [0, 0]
    store = TfodStore(tmp_path)
    assert store.verify() == []
    images = store.images("annotated")
    assert len(images) == 30 and len({i["id"] for i in images}) == 30
    assert sorted(store.classes) == ["cupa", "cupb"] and store.counters()["clicks"] == 30
    for image in images:                              # each image kept its own writer's box
        assert store.boxes(image["id"])[0].label == "cup" + image["reason"]


def test_an_image_keeps_the_labels_its_person_left_unboxed_until_judged_again(tmp_path):
    store = TfodStore(tmp_path / "store")
    (image_id,) = store.add_failure([np.zeros((48, 64, 3), np.uint8)], "servo", "lost", stamp=1.0,
                                    robot_pose=np.eye(4))
    store.add_classes(["mug", "domino"])
    store.annotate(image_id, [(4, 4, 20, 20, "mug")], unboxed=["domino"])
    assert store.image(image_id)["unboxed_labels"] == ["domino"]
    with pytest.raises(InvalidBox):
        store.annotate(image_id, [(4, 4, 20, 20, "mug")], unboxed=[""])
    assert store.image(image_id)["unboxed_labels"] == ["domino"]              # a refused call changes nothing
    store.annotate(image_id, [(4, 4, 20, 20, "mug")])                         # boxed again, everything in it
    assert "unboxed_labels" not in store.image(image_id)
    store.annotate(image_id, [(4, 4, 20, 20, "mug")], unboxed=["domino"])
    store.mark_negative(image_id)
    assert "unboxed_labels" not in store.image(image_id)
