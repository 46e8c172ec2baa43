"""Malformed few-shot examples are refused with the offending annotation named."""
import copy
import json

import numpy as np
import pytest

from models.coco import ExamplesError, load_examples


@pytest.fixture()
def coco(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((48, 64, 3), np.uint8))
    return {"images": [{"id": 1, "file_name": "a.png", "width": 64, "height": 48}],
            "annotations": [{"id": 11, "image_id": 1, "category_id": 3, "bbox": [4, 5, 20, 10]}],
            "categories": [{"id": 3, "name": "mug"}, {"id": 1, "name": "duck"}]}, tmp_path


def test_good_examples_parse(coco):
    data, root = coco
    es = load_examples(data, root)
    assert es.classes == ("duck", "mug")            # category-id order
    (ex,) = es.examples
    assert ex.labels == ("mug",)
    np.testing.assert_allclose(ex.boxes, [[4, 5, 24, 15]])
    assert len(es.digest) == 64 and es.image_ids == [1]


def test_true_negative_image_allowed(coco):
    data, root = coco
    data = copy.deepcopy(data)
    data["annotations"] = []
    es = load_examples(data, root)
    assert es.n_boxes == 0 and len(es.examples) == 1


def test_an_image_annotated_for_some_classes_knows_only_those(coco):
    """LVIS's neg_category_ids: the image is exhaustive for its boxes' classes and the listed ones."""
    data, root = coco
    (ex,) = load_examples(data, root).examples
    assert ex.known is None                          # plain COCO: every class boxed where it is
    data = copy.deepcopy(data)
    data["images"][0]["neg_category_ids"] = []
    (ex,) = load_examples(data, root).examples
    assert ex.known == {"mug"}                       # the unboxed duck may be in view
    data["images"][0]["neg_category_ids"] = [1]
    (ex,) = load_examples(data, root).examples
    assert ex.known == {"mug", "duck"}
    data["images"][0]["neg_category_ids"] = [5]
    with pytest.raises(ExamplesError, match="image id 1: 'neg_category_ids'"):
        load_examples(data, root)


@pytest.mark.parametrize("change, words", [
    ({"bbox": [4, 5, -3, 10]}, "non-positive size"),
    ({"bbox": [4, 5, 0, 10]}, "non-positive size"),
    ({"bbox": [50, 5, 30, 10]}, "outside"),
    ({"bbox": [-9, 5, 10, 10]}, "outside"),
    ({"bbox": [4, 5, 10]}, "bbox must be 4"),
    ({"bbox": [4, 5, float("nan"), 10]}, "bbox must be 4"),
    ({"category_id": 99}, "unknown category_id 99"),
    ({"image_id": 7}, "unknown image_id 7"),
])
def test_bad_annotation_named(coco, change, words):
    data, root = coco
    data = copy.deepcopy(data)
    data["annotations"][0].update(change)
    with pytest.raises(ExamplesError) as err:
        load_examples(data, root)
    assert "annotation id 11" in str(err.value) and words in str(err.value)


def test_missing_image_file_and_bad_json_named(coco, tmp_path):
    data, root = coco
    data = copy.deepcopy(data)
    data["images"][0]["file_name"] = "gone.png"
    with pytest.raises(ExamplesError, match="gone.png"):
        load_examples(data, root)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ExamplesError, match="bad.json: not valid JSON"):
        load_examples(bad)
    with pytest.raises(ExamplesError, match="nope.json: COCO file not found"):
        load_examples(tmp_path / "nope.json")


def test_file_paths_resolve_against_coco_folder(coco):
    data, root = coco
    path = root / "e.json"
    path.write_text(json.dumps(data))
    assert load_examples(path).examples[0].path == root / "a.png"
