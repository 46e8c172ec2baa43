"""Annotation server over HTTP: good requests change the store, bad ones are 4xx JSON and change nothing."""
from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import cv2
import httpx
import numpy as np
import py_trees
import pytest
from fastapi.testclient import TestClient
from helpers import GatedFit

from app.annotation_server import Monitor, create_app, start_server
from app.tfod_store import TfodStore
from app.trainer import Trainer

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture()
def store(tmp_path):
    s = TfodStore(tmp_path / "store", allow_new_classes=False, classes=["mug", "bowl"])
    s.add_failure([np.full((48, 64, 3), 90, np.uint8), np.full((48, 64, 3), 30, np.uint8)],
                  "find", "no detection in 8 poses", 4.0, robot_pose=np.eye(4), detector_version=0)
    return s


def _box(**kw):
    return {"boxes": [dict({"x1": 4, "y1": 4, "x2": 30, "y2": 20, "label": "mug", "seconds": 3.5}, **kw)]}


def test_annotate_and_negative_change_the_store_and_start_a_retrain(store, tmp_path):
    fit = GatedFit(gate=False)
    fit.release.set()
    with Trainer(store, tmp_path / "ckpt", fit) as trainer:
        client = TestClient(create_app(store, trainer))
        state = client.get("/api/state").json()
        assert [p["id"] for p in state["pending"]] == [1, 2] and state["pending"][0]["reason"].startswith("no det")
        png = client.get("/api/images/1/png")
        assert png.headers["content-type"] == "image/png"
        assert cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR)[0, 0, 0] == 90
        r = client.post("/api/annotate/1", json=dict(_box(), seconds=9.0))
        assert r.status_code == 200, r.text
        assert r.json()["image"]["state"] == "annotated" and r.json()["trainer"]["state"] in ("idle", "running", "done")
        assert client.post("/api/negative/2", json={"seconds": 1.5}).status_code == 200
        trainer.wait(5)
        assert fit.calls[-1] == 2                          # the refit saw the negative too
        c = client.get("/api/state").json()["counters"]
        assert c["clicks"] == 1 and c["annotation_seconds"] == 10.5 and c["examples"]["find"] == 2
        assert client.get("/api/trainer").json()["state"] == "done"
        assert store.boxes(1)[0].seconds == 3.5


@pytest.mark.parametrize("path, body, status, text", [
    ("/api/annotate/99", _box(), 404, "not in the store"),
    ("/api/annotate/1", _box(x2=65), 422, "outside"),
    ("/api/annotate/1", _box(x2=4), 422, "zero"),
    ("/api/annotate/1", _box(label="teapot"), 422, "unknown class"),
    ("/api/annotate/1", {"boxes": []}, 422, "mark_negative"),
    ("/api/annotate/1", {"boxes": [{"x1": 1}]}, 422, "field required"),
    ("/api/annotate/1", dict(_box(), extra=1), 422, "extra"),
    ("/api/annotate/1", {"boxes": "mug"}, 422, "list"),
    ("/api/annotate/..%2F..%2Fstore.json", _box(), 404, ""),
    ("/api/annotate/-1", _box(), 404, "not in the store"),
    ("/api/negative/abc", {}, 422, "integer"),
])
def test_bad_requests_are_refused_and_change_nothing(store, path, body, status, text):
    client = TestClient(create_app(store))
    before = store.path.read_bytes()
    r = client.post(path, json=body)
    assert r.status_code == status, r.text
    assert text.lower() in r.json()["error"].lower()
    assert store.path.read_bytes() == before


def test_oversized_bodies_bad_json_and_file_names(store):
    client = TestClient(create_app(store, max_body=4096))
    before = store.path.read_bytes()
    big = json.dumps({"boxes": [_box()["boxes"][0]] * 200}).encode()
    r = client.post("/api/annotate/1", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "body over" in r.json()["error"]
    # chunked (no content-length) is counted while streaming
    r = client.post("/api/annotate/1", content=iter([big[:3000], big[3000:]]),
                    headers={"content-type": "application/json"})
    assert r.status_code == 413
    r = client.post("/api/annotate/1", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 422
    for url in ("/api/images/..%2Fstore.json/png", "/static/..%2F..%2Ftfod_store.py", "/static/../config.py",
                "/api/images/1/../../store.json"):
        assert client.get(url).status_code == 404, url
    # zip import with a traversal name is refused
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("annotations.json", json.dumps({"images": [], "annotations": [], "categories": []}))
        z.writestr("../../evil.png", b"x")
    r = client.post("/api/import", content=buf.getvalue(), headers={"content-type": "application/zip"})
    assert r.status_code == 400 and "unsafe" in r.json()["error"]
    r = client.post("/api/import", content=b"hello", headers={"content-type": "text/plain"})
    assert r.status_code == 415
    assert not (store.root.parent.parent / "evil.png").exists()
    assert store.path.read_bytes() == before
    refused = client.get("/api/state").json()["refused"]         # refusals are counted
    assert refused["413"] == 2 and refused["404"] == 4 and refused["415"] == 1


TOKEN = "Xq3v9LrT2mKp7WzA"


def test_token_is_required_for_the_api_when_set(store):
    client = TestClient(create_app(store, token=TOKEN))
    assert client.get("/").status_code == 200                    # the page itself holds no data
    assert client.get("/api/state").status_code == 401
    assert client.get("/api/state", headers={"Authorization": "Bearer wrong"}).status_code == 401
    assert client.get("/api/state", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert client.get(f"/api/images/1/png?token={TOKEN}").status_code == 200
    with pytest.raises(ValueError, match="token"):
        start_server(store, host="0.0.0.0", port=0)


@pytest.mark.parametrize("weak", ["x", "s3cret", "a" * 40, "abcdefgabcdefgab"])
def test_a_weak_token_is_refused(store, weak):
    with pytest.raises(ValueError, match="16 random characters"):
        start_server(store, host="0.0.0.0", port=0, token=weak)
    with pytest.raises(ValueError, match="16 random characters"):
        create_app(store, token=weak)


def test_coco_zip_export_imports_into_another_store(store, tmp_path):
    client = TestClient(create_app(store))
    client.post("/api/annotate/1", json=_box())
    z = client.get("/api/export.zip")
    assert z.status_code == 200
    names = zipfile.ZipFile(io.BytesIO(z.content)).namelist()
    assert "annotations.json" in names and "images/000001_find.png" in names
    other = TfodStore(tmp_path / "other")
    r = TestClient(create_app(other)).post("/api/import?task=grasp", content=z.content,
                                           headers={"content-type": "application/zip"})
    assert r.status_code == 200, r.text
    assert r.json()["imported"]["added"] == 2 and other.counters()["clicks"] == 1
    assert other.counters()["examples"]["grasp"] == 1 and len(other.pending()) == 1
    # the same export, as plain COCO JSON, re-applied to the first store (matched by file name)
    coco = client.get("/api/export.json").json()
    coco["annotations"].append({"id": 50, "image_id": 2, "category_id": 2, "bbox": [0, 0, 10, 10],
                                "area": 100, "iscrowd": 0})
    r = client.post("/api/import", json=coco)
    assert r.status_code == 200 and store.image(2)["state"] == "annotated"


def test_monitor_shows_tree_frame_and_detections(store):
    monitor = Monitor()
    client = TestClient(create_app(store, monitor=monitor))
    assert client.get("/api/monitor/frame.jpg").status_code == 404
    root = py_trees.composites.Sequence("Tidy up", memory=True, children=[
        py_trees.behaviours.Success("Find"), py_trees.behaviours.Running("Servo")])
    root.tick_once()
    frame = np.zeros((120, 160, 3), np.uint8)
    monitor.update(tree=root, frame=frame, detections=[(20, 30, 80, 90, "mug", 0.97)], counters={"picks": 2})
    m = client.get("/api/monitor").json()
    assert m["tree"]["name"] == "Tidy up" and m["tree"]["status"] == "RUNNING"
    assert [(c["name"], c["status"]) for c in m["tree"]["children"]] == [("Find", "SUCCESS"), ("Servo", "RUNNING")]
    assert m["counters"] == {"picks": 2} and m["detections"][0]["label"] == "mug"
    jpg = cv2.imdecode(np.frombuffer(client.get("/api/monitor/frame.jpg").content, np.uint8), cv2.IMREAD_COLOR)
    assert jpg.shape == (120, 160, 3) and jpg[60, 20, 1] > 150 and jpg[60, 50].max() < 60   # the box is drawn
    with pytest.raises(ValueError, match="uint8"):
        monitor.update(frame=np.zeros((4, 4), np.float32))


def test_real_server_thread_and_cli_refuses_exposed_host_without_token(store, tmp_path):
    server = start_server(store, port=0)
    try:
        r = httpx.get(server.url + "api/state", timeout=5)
        assert r.status_code == 200 and len(r.json()["pending"]) == 2
        assert "<canvas" in httpx.get(server.url, timeout=5).text
        # a DNS-rebinding page (foreign Host) and a cross-site form post (simple content type) are refused
        assert httpx.get(server.url + "api/state", headers={"Host": "evil.example:80"}, timeout=5).status_code == 400
        before = store.path.read_bytes()
        r = httpx.post(server.url + "api/negative/1", content=b"", timeout=5,
                       headers={"content-type": "application/x-www-form-urlencoded"})
        assert r.status_code == 415 and store.path.read_bytes() == before
    finally:
        server.stop()
    p = subprocess.run([sys.executable, "-m", "app.cli", "annotate", "--store", str(tmp_path / "s"),
                        "--host", "0.0.0.0"], cwd=ROOT, capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))
    assert p.returncode == 2 and "token" in p.stdout + p.stderr


def test_cli_server_in_its_own_process_sees_the_missions_store(tmp_path):
    """`clickbot annotate` in one process, the mission's store writes in another (this one)."""
    import socket
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    folder = tmp_path / "store"
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "annotate", "--store", str(folder), "--port", str(port),
                             "--no-train"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)))
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"annotation page: http://127.0.0.1:{port}/"), line
        mission = TfodStore(folder)
        (i,) = mission.add_failure(np.full((48, 64, 3), 50, np.uint8), "depth", "box vanished", 7.0)
        url = f"http://127.0.0.1:{port}/api/"
        assert [p["id"] for p in httpx.get(url + "state", timeout=5).json()["pending"]] == [i]
        r = httpx.post(url + f"annotate/{i}", json=_box(label="cup"), timeout=5)
        assert r.status_code == 200 and r.json()["trainer"] is None
        assert mission.image(i)["state"] == "annotated" and mission.boxes(i)[0].label == "cup"
    finally:
        proc.terminate()
        assert proc.wait(10) == 0
        proc.stdout.close()


def _zip(entries: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
    return buf.getvalue()


def test_import_never_reads_a_server_path(store, tmp_path):
    """A JSON string body used to be taken as a path on the server: its folder's images were imported."""
    outside = tmp_path / "outside"
    outside.mkdir()
    cv2.imwrite(str(outside / "secret.png"), np.full((48, 64, 3), 200, np.uint8))
    (outside / "annotations.json").write_text(json.dumps({
        "images": [{"id": 1, "file_name": "secret.png", "width": 64, "height": 48}],
        "annotations": [], "categories": []}))
    client = TestClient(create_app(store))
    before = store.path.read_bytes()
    for body in (json.dumps(str(outside / "annotations.json")), json.dumps(str(tmp_path / "missing.json")), "[1]"):
        r = client.post("/api/import", content=body.encode(), headers={"content-type": "application/json"})
        assert r.status_code == 400 and "COCO JSON object" in r.json()["error"], r.text
        assert "exist" not in r.json()["error"] and "not found" not in r.json()["error"]   # no path oracle
    assert store.path.read_bytes() == before and len(store.images()) == 2


def _coco(**image):
    return {"images": [dict({"id": 1, "file_name": "a.png", "width": 64, "height": 48}, **image)],
            "annotations": [], "categories": [{"id": 1, "name": "mug"}]}


@pytest.mark.parametrize("body, text", [
    (json.dumps(_coco(id=1)).replace('"id": 1, "file', '"id": Infinity, "file'), "Infinity"),
    (json.dumps(_coco(id=1)).replace('"id": 1, "name"', '"id": NaN, "name"'), "NaN"),
    (json.dumps(_coco(id=1.5)), "integer"),
    (json.dumps(_coco(id=True)), "integer"),
    (json.dumps(_coco(width=0)), "width"),
    (json.dumps(_coco(file_name="a\u0000.png")), "file_name"),
])
def test_malformed_coco_json_is_a_4xx_naming_the_problem(store, body, text):
    client = TestClient(create_app(store))
    before = store.path.read_bytes()
    r = client.post("/api/import", content=body.encode(), headers={"content-type": "application/json"})
    assert r.status_code == 400 and text in r.json()["error"], r.text
    assert store.path.read_bytes() == before


def test_malformed_zips_are_a_4xx_naming_the_problem(store):
    client = TestClient(create_app(store))
    before = store.path.read_bytes()
    coco = json.dumps({"images": [], "annotations": [], "categories": []}).encode()
    nul = _zip({"annotations.json": json.dumps(_coco(file_name="images/a\u0000.png")).encode(), "images/a.png": b"x"})
    damaged = bytearray(_zip({"annotations.json": coco, "images/a.png": b"x" * 1000}))
    at = damaged.index(b"x" * 1000)
    damaged[at:at + 10] = b"y" * 10          # the data no longer match the CRC the entry declares
    for raw, text in ((nul, "file_name"), (bytes(damaged), "damaged zip"), (b"PK\x03\x04junk", "not a zip")):
        r = client.post("/api/import", content=raw, headers={"content-type": "application/zip"})
        assert r.status_code == 400 and text in r.json()["error"], r.text
    assert store.path.read_bytes() == before
