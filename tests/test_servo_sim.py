"""In the simulator (a real simulator process on loopback): learn L+ with the paper's update from
the 8-motion cycle (half of it by default, all of it in the slow variant), then the learned
controller servos a pushed object back to s* within 5 px.

Boxes are the simulator's ground truth through the bench's detector-noise model (the scorer's door
to ground truth, drivers.sim_services); the learner and the servo loop see only detections and
the driver's measured motion. 320x240 camera and 4 motions keep the default variant near a minute.
"""
import asyncio

import numpy as np
import pytest

from app.bench import vs_learning as bench
from app.config import load_config
from models.vs_learning import ServoLearner

SMALL = ["robot.hand_camera.width=320", "robot.hand_camera.height=240", "robot.hand_camera.fx=102.75",
         "robot.hand_camera.fy=102.75", "robot.hand_camera.cx=160.0", "robot.hand_camera.cy=120.0",
         "servo.s_star=[160.0,120.0]", "vs_learning.speed_m_s=0.15"]


@pytest.mark.parametrize("updates, checks", [
    pytest.param(4, 1, id="half-cycle"),                                  # default: about a minute
    pytest.param(8, 2, id="full-cycle", marks=pytest.mark.slow),
])
def test_learned_controller_servos_object_to_target_in_sim(updates, checks):
    from app.evaluation.sim_services import SimServices
    from drivers.factory import make_driver

    cfg = bench.bench_config(load_config(None, SMALL + [f"vs_learning.max_updates={updates}"]))

    async def scenario():
        sim = cfg.sim.model_copy(update={"scene": "vosvs", "seed": 0, "head_camera": False})
        driver = make_driver(cfg.robot, cfg.zenoh, sim, start_sim=True)
        async with driver:
            services = SimServices(cfg.robot, cfg.zenoh, driver.endpoint)
            try:
                stage = bench.Stage(cfg, driver, services, seed=0)
                await stage.setup()
                observe = bench.make_observer(stage, None, np.random.default_rng(0), {})
                learner = ServoLearner.from_config(cfg, "clickbot")
                lplus = await learner.learn(driver, observe, stage.target.label, s_star=cfg.servo.s_star)
                results = [await bench.servo_check(stage, observe, lplus, cfg.servo.tolerance_grasp_px)
                           for _ in range(checks)]
                return learner, lplus, results
            finally:
                services.close()

    learner, lplus, results = asyncio.run(scenario())
    assert learner.updates == updates
    # optical frame, camera looking down: moving +x moves the image -x, so both diagonal entries are
    # negative, about -Z/f (Z ~ 0.12 m above the object, f = 102.75 px); H keeps the cross terms at 0
    assert -3e-3 < lplus[0, 0] < -4e-4 and -3e-3 < lplus[1, 1] < -4e-4, lplus
    assert lplus[0, 1] == 0 and lplus[1, 0] == 0 and not np.any(lplus[2:])
    assert len(results) == checks and all(c["success"] for c in results), results
    assert all(c["final_error_px"] < 5 for c in results)


def test_the_bench_keeps_each_trial_and_a_rerun_resumes_without_learning_again(tmp_path, capsys):
    cfg = load_config(None, SMALL)                         # the bench's own cap, not the mission's 32
    args = type("A", (), {"trials": 1, "oracle_boxes": True, "formulations": ["clickbot"], "full_fit": False,
                          "max_updates": 4, "out": str(tmp_path), "plot": str(tmp_path / "entries.png"),
                          "json": None})()
    first = asyncio.run(bench.run(args, cfg))
    assert first["formulations"]["clickbot"]["updates"] == [4]
    assert first["servo_trials"] and first["servo_trials"][0]["success"]
    assert (tmp_path / "entries.png").is_file()
    kept = (tmp_path / "trials.json").read_text()
    capsys.readouterr()
    again = asyncio.run(bench.run(args, cfg))
    assert (tmp_path / "trials.json").read_text() == kept                 # nothing ran again
    assert "kept from" in capsys.readouterr().err
    assert again["formulations"] == first["formulations"]


def test_the_bench_reports_the_updates_at_a_looser_stop_from_the_same_runs():
    def run(steps, converged=True):        # L+ after each update, dx/ds_x changing by `steps`
        history = [np.zeros((6, 2))]
        for d in steps:
            history.append(history[-1] + np.diag([d, 0, 0, 0, 0, 0])[:, :2])
        return {"updates": len(steps), "converged": converged, "lplus": history[-1].tolist(),
                "history": [h.tolist() for h in history], "seconds": 1.0, "robot_seconds": 1.0}

    records = [run([1e-4, 4e-6, 1e-6, 4e-7]), run([1e-4, 2e-5, 4e-7]), run([1e-4, 2e-5, 8e-6, 2e-6, 4e-7]),
               run([1e-4, 5e-5], converged=False)]                 # hit max_updates
    out = bench.summarise(records, (1e-5, 5e-6))
    assert out["updates"] == [4, 3, 5, 2] and out["converged"] == 3
    at = out["looser_stops"]["1e-05"]
    assert at["stopped"] == 3 and at["updates"] == [2, 3, 3]
    assert at["entry_mean"]["dx/ds_x"] == pytest.approx((1.04e-4 + 1.204e-4 + 1.28e-4) / 3)
    assert out["looser_stops"]["5e-06"]["updates"] == [2, 3, 4]


def test_the_bench_refuses_a_looser_stop_that_is_not_looser(tmp_path):
    cfg = load_config(None, SMALL)
    args = type("A", (), {"trials": 1, "oracle_boxes": True, "formulations": ["clickbot"], "looser_stops": [1e-7],
                          "out": str(tmp_path), "plot": None, "json": None})()
    with pytest.raises(ValueError, match="looser-stops"):
        asyncio.run(bench.run(args, cfg))
