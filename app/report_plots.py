"""`clickbot report R.json --out DIR`: a mission report as figures people would rather look at than read.

- `timeline.png`: one row per leaf, each run a bar coloured by how it ended (succeeded, failed,
  stopped), and a TFOD row with each update (annotation, then the detector's fit hatched), against
  seconds of the mission (the report's `spans` and `updates`; reports from before spans were
  recorded have no timeline).
- `depth.png`: every Depth's estimate against the camera's travel (`depth.method` on the Depth's own
  boxes and motion), the simulator's true depth dashed when the report was scored.
- `clicks.png`: clicks (boxes drawn) and examples per TFOD task.
Prints JSON {"report", "figures": {name: path}, "skipped": {name: why}}.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

from app.bench import print_result
from app.bench.depth_replay import convergence, replay_runs
from drivers.atomic_file import write_atomic
from models.depth_methods import depth_method

TASKS = ("find", "servo", "depth", "grasp", "place")
STATUS_COLOURS = {"SUCCESS": "#2e7d32", "FAILURE": "#c62828", "INVALID": "#9e9e9e"}


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> None:
    write_atomic(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    _pyplot().close(fig)


def timeline(report: dict, path: Path) -> None:
    """Leaf runs and TFOD updates against mission seconds."""
    plt = _pyplot()
    spans = report["spans"]
    rows = list(dict.fromkeys(s["node"] for s in spans))
    fits = {f["version"]: f["seconds"] for f in report.get("detector_fits") or []}
    fig, ax = plt.subplots(figsize=(10, 0.42 * (len(rows) + 1) + 1.2))
    for s in spans:
        ax.barh(rows.index(s["node"]), s["end_s"] - s["start_s"], left=s["start_s"], height=0.6,
                color=STATUS_COLOURS.get(s["status"], "#616161"))
    tfod_row = len(rows)
    for u in report.get("updates", []):
        if u.get("started_s") is None or u.get("ended_s") is None:
            continue
        ax.barh(tfod_row, u["ended_s"] - u["started_s"], left=u["started_s"], height=0.6, color="#ef6c00")
        fit = fits.get(u.get("detector_version")) if u.get("refitted") else None
        if fit:
            ax.barh(tfod_row, fit, left=u["ended_s"] - fit, height=0.6, color="#ffb74d", hatch="//",
                    edgecolor="#ef6c00")
        ax.text(u["started_s"], tfod_row + 0.42, u["task"], fontsize=7)
    ax.set_yticks(range(len(rows) + 1), rows + ["TFOD update"])
    ax.invert_yaxis()
    ax.set_xlabel("mission seconds (wall)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in ("#2e7d32", "#c62828", "#9e9e9e", "#ef6c00", "#ffb74d")]
    ax.legend(handles, ["succeeded", "failed (criterion or error)", "stopped", "annotation", "fit"], fontsize=7,
              loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=5, frameon=False)
    clicks = sum(u["boxes"] for u in report.get("updates", []))      # this mission's (a store may hold prior ones)
    ax.set_title(f"{report.get('mission', 'mission')} {report.get('scene', '')} seed {report.get('seed', '')}: "
                 f"{sum(o['placed'] for o in report['objects'])} / {len(report['objects'])} placed, "
                 f"{clicks} clicks, {report['wall_seconds']:.0f} s", fontsize=9)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    _save(fig, path)


def depth_figure(report: dict, path: Path, method) -> None:
    """Every Depth's estimate (by `method`) against travel; the true depth dashed where the report was scored."""
    plt = _pyplot()
    scored = report.get("scored")
    runs, _ = replay_runs(report) if scored else ([{**r, "run": k} for k, r in enumerate(report["depth_runs"])], [])
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for k, run in enumerate(runs):
        points = convergence(run, method)
        colour = f"C{k % 10}"
        if points:
            travel, estimate = zip(*points)
            ax.plot(travel, estimate, color=colour, lw=1.2, label=f"{run['label']} ({run['run']})")
        if "truth_m" in run:
            ax.axhline(run["truth_m"], color=colour, ls="--", lw=0.8)
    ax.set_xlabel("camera travel along the approach (m)")
    ax.set_ylabel("depth estimate at the last pose (m)")
    ax.set_ylim(0, 0.8)
    ax.set_title("Depth: estimate against travel" + (" (true depth dashed)" if scored else ""), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    _save(fig, path)


def clicks_figure(report: dict, path: Path) -> None:
    """Clicks and examples per TFOD task."""
    plt = _pyplot()
    clicks = {t: sum(u["boxes"] for u in report.get("updates", []) if u["task"] == t) for t in TASKS}
    examples = {t: report.get("examples", {}).get(t, 0) for t in TASKS}
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    x = range(len(TASKS))
    ax.bar([i - 0.2 for i in x], [clicks[t] for t in TASKS], width=0.4, label="clicks (boxes drawn)")
    ax.bar([i + 0.2 for i in x], [examples[t] for t in TASKS], width=0.4, label="examples (annotated images)")
    ax.set_xticks(list(x), TASKS)
    ax.set_title(f"Task-focused annotation: {sum(clicks.values())} clicks in this mission", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    _save(fig, path)


def main(args, cfg) -> int:
    """Handler of `clickbot report`."""
    try:
        report = json.loads(Path(args.report).read_text())
        report["objects"], report["clicks"]                      # noqa: B018 - a mission report has both
    except (OSError, ValueError, KeyError, TypeError) as exc:
        print(f"clickbot report: {args.report}: not a mission report ({type(exc).__name__}: {exc})", file=sys.stderr)
        return 2
    out = Path(args.out or Path(args.report).with_suffix(""))
    out.mkdir(parents=True, exist_ok=True)
    figures, skipped = {}, {}
    if report.get("spans"):
        timeline(report, out / "timeline.png")
        figures["timeline"] = str(out / "timeline.png")
    else:
        skipped["timeline"] = "the report has no leaf spans (written before they were recorded)"
    if report.get("depth_runs"):
        depth_figure(report, out / "depth.png", depth_method(cfg.depth.method, cfg.robot.hand_camera))
        figures["depth"] = str(out / "depth.png")
    else:
        skipped["depth"] = "no Depth finished in this mission"
    clicks_figure(report, out / "clicks.png")
    figures["clicks"] = str(out / "clicks.png")
    print_result({"report": str(args.report), "figures": figures, "skipped": skipped}, args.json)
    return 0
