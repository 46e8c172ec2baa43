#!/usr/bin/env python3
"""Drive the annotation page of a live mission from a shell: a person's hands in headless Chromium.

On a headless machine a person cannot click in a browser window, but they can look at screenshots
and say where the box goes. This keeps ONE Chromium page open on the mission's annotation page
(so the page's own clock times each box, as it would for a person at a desk) and performs the
mouse and key actions it is told, one command at a time:

    scripts/annotate_mission.py open  --url http://127.0.0.1:8765/ --dir /tmp/web/ui &   # the browser
    scripts/annotate_mission.py do --dir /tmp/web/ui state              # queue, trainer, counters (JSON)
    scripts/annotate_mission.py do --dir /tmp/web/ui shot queue.png     # screenshot of the page
    scripts/annotate_mission.py do --dir /tmp/web/ui image 7 img7.png   # one pending image at full size
    scripts/annotate_mission.py do --dir /tmp/web/ui select 7           # click queue item #7
    scripts/annotate_mission.py do --dir /tmp/web/ui class marker       # type a class name (Enter)
    scripts/annotate_mission.py do --dir /tmp/web/ui draw 300 200 360 260   # drag a box (image px)
    scripts/annotate_mission.py do --dir /tmp/web/ui submit [7]         # Enter [only if #7 is shown]
    scripts/annotate_mission.py do --dir /tmp/web/ui negative [7]       # n (true negative) [same check]
    scripts/annotate_mission.py do --dir /tmp/web/ui monitor mon.png    # screenshot of /monitor
    scripts/annotate_mission.py do --dir /tmp/web/ui quit

Every action goes through the page's mouse and keyboard handlers (Playwright mouse events at the
canvas position of the image pixel), never through the JSON API, so what the page records (boxes,
seconds per box) is what a person's hands would have produced. Each command's result is a JSON
line; the session log (`<dir>/log.jsonl`) keeps every action with its wall time.
"""
from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
import time
from pathlib import Path

from drivers.atomic_file import write_json_atomic, write_text_atomic

CHROMIUM = "/usr/bin/chromium"
LAUNCH_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync"]


class PagePerson:
    """The annotation page plus a monitor tab in one Chromium; actions in image pixels."""

    def __init__(self, context, url: str):
        self.url = url if url.endswith("/") or "?" in url else url + "/"
        self.page = context.pages[0] if context.pages else context.new_page()
        self.errors: list[str] = []
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.goto(self.url)
        self.page.wait_for_selector("#canvas")
        self.monitor = context.new_page()
        self.monitor.goto(self._monitor_url())

    def _monitor_url(self) -> str:
        base, _, query = self.url.partition("?")
        return base + "monitor" + ("?" + query if query else "")

    def current(self) -> int | None:
        v = self.page.evaluate("window.annotator.current ? window.annotator.current.id : null")
        return None if v is None else int(v)

    def at(self, x: float, y: float) -> tuple[float, float]:
        """Image px -> viewport px: the image fills the canvas's content box, inside its border."""
        scale = self.page.evaluate("window.annotator.scale")
        box = self.page.locator("#canvas").bounding_box()
        left, top = self.page.evaluate("[document.getElementById('canvas').clientLeft, "
                                       "document.getElementById('canvas').clientTop]")
        return box["x"] + left + x * scale, box["y"] + top + y * scale

    def state(self) -> dict:
        s = self.page.evaluate("""async () => {
            const r = await fetch('api/state' + location.search); return await r.json(); }""")
        return {"current": self.current(),
                "pending": [{k: p[k] for k in ("id", "task", "reason", "detector_version")} for p in s["pending"]],
                "classes": s["classes"], "counters": s["counters"],
                "trainer": {k: s["trainer"].get(k) for k in ("state", "fraction", "queued", "checkpoint_version",
                                                             "job", "seconds", "examples", "boxes", "error")},
                "page_boxes": self.page.evaluate("window.annotator.boxes"),
                "progress_text": (self.page.inner_text("#progress-state") + " "
                                  + self.page.inner_text("#progress-detail")),
                "message": self.page.inner_text("#message"), "error": self.page.inner_text("#error"),
                "js_errors": list(self.errors)}

    def do(self, words: list[str]) -> dict:
        cmd, args = words[0], words[1:]
        p = self.page
        if cmd == "state":
            return self.state()
        if cmd == "reload":
            p.reload()
            p.wait_for_selector("#canvas")
            return {"current": self.current()}
        if cmd == "wait-queue":                       # until a pending image is shown (timeout s)
            timeout = float(args[0]) if args else 600
            p.wait_for_function("window.annotator.current !== null", timeout=timeout * 1000)
            return self.state()
        if cmd == "shot":
            p.screenshot(path=args[0], full_page=True)
            return {"saved": args[0], "current": self.current()}
        if cmd == "image":                            # the pending image itself, full resolution
            data = p.evaluate("""async (id) => {
                const r = await fetch('api/images/' + id + '/png' + location.search);
                const b = new Uint8Array(await r.arrayBuffer());
                let s = ''; for (const c of b) s += String.fromCharCode(c); return btoa(s); }""", int(args[0]))
            import base64
            Path(args[1]).write_bytes(base64.b64decode(data))
            return {"saved": args[1]}
        if cmd == "select":
            p.click(f"#queue li[data-id='{int(args[0])}']")
            p.wait_for_function(f"window.annotator.current && window.annotator.current.id === {int(args[0])}")
            return {"current": self.current()}
        if cmd == "class":
            p.fill("#class-input", " ".join(args))
            p.press("#class-input", "Enter")
            return {"class": " ".join(args)}
        if cmd == "key":
            p.locator("#canvas").focus()
            p.keyboard.press(args[0])
            return {"pressed": args[0]}
        if cmd in ("draw", "drag"):                   # drag from (x1, y1) to (x2, y2) in image pixels
            x1, y1, x2, y2 = (float(a) for a in args[:4])
            p.mouse.move(*self.at(x1, y1))
            p.mouse.down()
            p.mouse.move(*self.at(x2, y2), steps=8)
            p.mouse.up()
            return {"boxes": p.evaluate("window.annotator.boxes")}
        if cmd == "delete":
            p.locator("#canvas").focus()
            p.keyboard.press("Delete")
            return {"boxes": p.evaluate("window.annotator.boxes")}
        if cmd in ("submit", "negative"):
            image = self.current()
            if args and int(args[0]) != image:            # `submit 7`: only if #7 is the image shown
                raise ValueError(f"image #{image} is shown, not #{int(args[0])}: nothing submitted")
            p.locator("#canvas").focus()
            p.keyboard.press("Enter" if cmd == "submit" else "n")
            p.wait_for_function(f"(window.annotator.current ? window.annotator.current.id : null) !== {image} || "
                                "document.getElementById('error').textContent !== ''", timeout=10000)
            return {"image": image, **self.state()}
        if cmd == "monitor":
            self.monitor.bring_to_front()
            self.monitor.wait_for_timeout(1200)          # two polls: tree and frame are current
            self.monitor.screenshot(path=args[0], full_page=True)
            tree = self.monitor.inner_text("#tree")
            p.bring_to_front()
            return {"saved": args[0], "tree": tree, "detections": self.monitor.inner_text("#detections"),
                    "counters": self.monitor.inner_text("#counters")}
        raise ValueError(f"unknown command {cmd!r}")


def serve(url: str, folder: Path, timeout_s: float) -> int:
    from playwright.sync_api import sync_playwright

    folder.mkdir(parents=True, exist_ok=True)
    log = folder / "log.jsonl"
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            user_data_dir=tempfile.mkdtemp(prefix="chromium-"), executable_path=CHROMIUM, headless=True,
            args=LAUNCH_ARGS, viewport={"width": 1320, "height": 900})
        person = None
        deadline = time.monotonic() + timeout_s
        while person is None:                         # the mission starts its server after the robot connects
            try:
                person = PagePerson(context, url)
            except Exception as exc:
                if time.monotonic() > deadline:
                    print(f"cannot open {url}: {exc}", file=sys.stderr)
                    return 1
                time.sleep(2)
        (folder / "ready").write_text(url)
        n = 0
        while True:
            cmd_file = folder / f"cmd-{n}.txt"
            if not cmd_file.exists():
                person.page.wait_for_timeout(200)     # keeps the page's timers and polling running
                continue
            words = shlex.split(cmd_file.read_text())
            t0 = time.time()
            try:
                result = {"ok": True, **person.do(words)} if words[0] != "quit" else {"ok": True, "quit": True}
            except Exception as exc:
                result = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
            result["t"] = round(t0, 3)
            write_json_atomic(folder / f"result-{n}.json", result, indent=1)
            with log.open("a") as f:
                f.write(json.dumps({"t": round(t0, 3), "cmd": words, "ok": result["ok"]}) + "\n")
            n += 1
            if words[0] == "quit":
                context.close()
                return 0


def send(folder: Path, words: list[str], timeout_s: float) -> int:
    n = 0
    while (folder / f"cmd-{n}.txt").exists():
        n += 1
    write_text_atomic(folder / f"cmd-{n}.txt", shlex.join(words))
    result = folder / f"result-{n}.json"
    deadline = time.monotonic() + timeout_s
    while not result.exists():
        if time.monotonic() > deadline:
            print(f"no answer to {words} within {timeout_s} s (is `open` running?)", file=sys.stderr)
            return 1
        time.sleep(0.1)
    text = result.read_text()
    print(text)
    return 0 if json.loads(text)["ok"] else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    o = sub.add_parser("open", help="open the page and perform commands until `quit`")
    o.add_argument("--url", default="http://127.0.0.1:8765/")
    o.add_argument("--dir", type=Path, required=True)
    o.add_argument("--wait", type=float, default=600, help="seconds to wait for the server to come up")
    d = sub.add_parser("do", help="perform one command in the open page and print its result")
    d.add_argument("--dir", type=Path, required=True)
    d.add_argument("--timeout", type=float, default=700)
    d.add_argument("words", nargs=argparse.REMAINDER)
    args = ap.parse_args(argv)
    if args.mode == "open":
        return serve(args.url, args.dir, args.wait)
    return send(args.dir, args.words, args.timeout)


if __name__ == "__main__":
    sys.exit(main())
