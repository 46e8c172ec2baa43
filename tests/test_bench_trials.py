"""Repeated-trial benchmarks resume: a finished trial is kept and not run again, a run with other
arguments is refused (naming the argument), and the TFOD benchmark's per-class figure is drawn."""
import json

import pytest

from app.bench.tfod import aggregate, plot_per_class
from app.bench.trials import TrialLog, TrialsMismatch


def test_a_rerun_skips_the_finished_trials_and_runs_the_rest(tmp_path):
    ran = []
    log = TrialLog(tmp_path, "demo", {"k": [1, 2]})
    for key in log.pending(["a", "b", "c"]):
        ran.append(key)
        log.record(key, {"value": len(ran)})
        if key == "b":
            break                                   # interrupted after two trials
    again = TrialLog(tmp_path, "demo", {"k": [1, 2]})
    for key in again.pending(["a", "b", "c"]):
        ran.append(key)
        again.record(key, {"value": len(ran)})
    assert ran == ["a", "b", "c"]
    assert [r["value"] for r in again.ordered(["a", "b", "c"])] == [1, 2, 3]
    assert json.loads((tmp_path / "trials.json").read_text())["results"]["c"] == {"value": 3}


def test_other_arguments_or_another_bench_are_refused(tmp_path):
    TrialLog(tmp_path, "demo", {"trials": 10}).record("a", {"x": 1})
    with pytest.raises(TrialsMismatch, match="trials=10.*now 5"):
        TrialLog(tmp_path, "demo", {"trials": 5})
    with pytest.raises(TrialsMismatch, match="bench 'demo', not 'other'"):
        TrialLog(tmp_path, "other", {"trials": 10})
    (tmp_path / "trials.json").write_text("{half")
    with pytest.raises(TrialsMismatch, match="not valid JSON"):
        TrialLog(tmp_path, "demo", {"trials": 10})


def test_the_per_class_ap_figure_has_a_bar_per_class_and_k(tmp_path):
    import matplotlib.image

    def trial(ap, duck):
        return {"ap": ap, "ap50": ap, "ap75": ap, "aps": 0, "apm": 0, "apl": ap, "train_seconds": 1.0,
                "train_cpu_seconds": 1.0, "infer_ms": 5.0, "per_class": {"duck": duck, "mug": 2 * duck}}
    agg = aggregate([trial(30.0, 10.0), trial(40.0, 20.0)])
    assert agg["ap"] == 35.0 and agg["ap_range"] == [30.0, 40.0] and agg["per_class_range"]["mug"] == [20.0, 40.0]
    path = tmp_path / "ap.png"
    plot_per_class({"k": {"1": agg, "4": aggregate([trial(50.0, 30.0)])}}, path)
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 200 and image.shape[1] > 400


def test_a_mission_stopped_by_a_signal_is_not_a_finished_trial():
    from app.bench.trials import Interrupted, check_interrupted

    check_interrupted({"stopped": None})
    check_interrupted({"stopped": "wall-time limit 60 s"})
    for sig in ("SIGINT", "SIGTERM"):
        with pytest.raises(Interrupted, match=f"stopped by {sig}"):
            check_interrupted({"stopped": sig})
