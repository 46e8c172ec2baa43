"""The crash-safe JSON writer: what it writes is strict JSON that any reader takes."""
import json
import logging

import numpy as np

from drivers.atomic_file import write_json_atomic


def test_a_report_with_a_nan_is_written_as_strict_json_with_null_and_a_warning(tmp_path, caplog):
    report = {"clicks": 3, "depth": {"estimates": [0.21, float("nan"), np.float64(np.inf)]}, "pose": np.eye(2)}
    with caplog.at_level(logging.WARNING):
        path = write_json_atomic(tmp_path / "report.json", report)
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    back = json.loads(text, parse_constant=lambda name: (_ for _ in ()).throw(ValueError(name)))
    assert back == {"clicks": 3, "depth": {"estimates": [0.21, None, None]}, "pose": [[1.0, 0.0], [0.0, 1.0]]}
    assert "depth.estimates[1], depth.estimates[2]" in caplog.text
