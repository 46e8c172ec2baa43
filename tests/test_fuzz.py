"""Property-based fuzzing of everything that parses outside input: the CDR decoders, the COCO import,
the config loader and the annotation API. Whatever arrives, the answer is a clear refusal of the
input's own kind (MalformedMessage, StoreError, ConfigError, a 4xx), never a crash, and a refused
input changes nothing. Thorough run: `--hypothesis-profile=long` (tests/conftest.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st

from app.annotation_server import create_app
from app.config import ConfigError, load_config
from app.tfod_store import StoreError, TfodStore
from drivers import wire

DECODERS = [wire.decode_image, wire.decode_joint_state, wire.decode_odometry, wire.decode_twist,
            wire.decode_joint_trajectory, wire.decode_float64]
VALID = [wire.encode_image(np.zeros((4, 6, 3), np.uint8), 1.5, "rgb8"),
         wire.encode_joint_state(2.0, {"a": 0.1, "b": 0.2}, {"a": 0.0, "b": 1.0}),
         wire.encode_odometry(3.0, np.eye(4), np.arange(6.0)),
         wire.encode_twist(np.arange(6.0)),
         wire.encode_joint_trajectory(["j1", "j2"], [wire.TrajectoryPoint([0.1, 0.2], [], 1.0)]),
         wire.encode_float64(4.0)]


def _decodes_or_is_malformed(decode, payload: bytes) -> None:
    try:
        decode(payload)
    except wire.MalformedMessage:
        pass


@given(st.sampled_from(range(len(DECODERS))), st.binary(max_size=512))
def test_cdr_decoders_take_any_bytes(which, payload):
    _decodes_or_is_malformed(DECODERS[which], payload)


@given(st.sampled_from(range(len(VALID))), st.data())
def test_cdr_decoders_take_mutated_messages(which, data):
    raw = bytearray(VALID[which])
    for _ in range(data.draw(st.integers(1, 8))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    for decode in (DECODERS[which], wire.decode_image):
        _decodes_or_is_malformed(decode, bytes(raw[:cut]))


JSON = st.recursive(st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats() | st.text(max_size=12),
                    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
                    max_leaves=20)
COCO_IMAGE = st.fixed_dictionaries({"id": JSON | st.integers(0, 3), "file_name": JSON | st.sampled_from(["a.png", "x"]),
                                    "width": JSON | st.just(64), "height": JSON | st.just(48)})
COCO_ANN = st.fixed_dictionaries({"id": JSON, "image_id": JSON | st.integers(0, 3), "category_id": JSON | st.just(1),
                                  "bbox": JSON | st.lists(st.floats(-10, 100) | JSON, min_size=4, max_size=4)})
COCO = st.fixed_dictionaries({"images": st.lists(COCO_IMAGE, max_size=3) | JSON,
                              "annotations": st.lists(COCO_ANN, max_size=3) | JSON,
                              "categories": st.lists(st.fixed_dictionaries({"id": JSON | st.just(1),
                                                                            "name": JSON | st.just("mug")}),
                                                     max_size=2) | JSON}) | JSON


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    s = TfodStore(tmp_path_factory.mktemp("fuzz") / "store")
    s.add_failure([np.full((48, 64, 3), 90, np.uint8)], "find", "no detection", 1.0)
    return s


@given(COCO, st.booleans())
def test_coco_import_refuses_or_imports_and_never_breaks_the_store(store, coco, negatives):
    before = store.path.read_bytes()
    try:
        store.import_coco(coco, None, negatives=negatives)
    except StoreError:
        assert store.path.read_bytes() == before
    assert store.verify() == []


FIELDS = ["vs_learning.alpha", "servo.max_missing", "robot.topics.odom", "zenoh.endpoint", "robot.namespace",
          "sim.mode", "detector.confidence", "annotation.token", "robot.hand_camera.cx", "new.section", "servo"]


@given(st.sampled_from(FIELDS), st.text(max_size=30))
def test_config_overrides_load_or_give_a_config_error(field, value):
    try:
        load_config(overrides=[f"{field}={value}"])
    except ConfigError as exc:
        assert str(exc)


PATHS = ["/api/annotate/1", "/api/negative/1", "/api/import", "/api/annotate/999", "/api/skip/1", "/api/retrain"]


@given(st.sampled_from(PATHS), JSON | COCO)
def test_the_annotation_api_answers_any_json_with_a_non_500(store, path, body):
    client = TestClient(create_app(store))
    before = store.path.read_bytes()
    r = client.post(path, content=json.dumps(body).encode(), headers={"content-type": "application/json"})
    assert r.status_code < 500, (path, body, r.text)
    if r.status_code >= 400:
        assert store.path.read_bytes() == before and "error" in r.json()
