"""The annotation page and live monitor: a person draws boxes on TFOD failure images.

`clickbot annotate --store DIR [--host H] [--port N]` serves one store; a mission run with
`--annotator web` calls `start_server(store, ...)` and gets the same page in-process.

    /            queue of pending failure images (task + reason, "k/n" of the failure's images),
                 canvas to draw / move / resize / delete boxes, class picker (typed new names
                 allowed), negative, submit, keyboard shortcuts, time per box; retrain progress
                 bar (a refit starts when the last pending image of a failure is judged)
    /monitor     behaviour tree with each node's status, latest hand frame with detections,
                 mission counters, strip charts of the servo error and the depth estimate, the
                 TFOD queue and the fit's progress - fed in-process by `Monitor.update(...)` and
                 `Monitor.add_point(...)`; every mission run with `--monitor` serves it
    /api/...     JSON API used by both pages (see `create_app`), COCO export / import

Bound to 127.0.0.1 by default. Any other host needs a token (cfg.annotation.token), sent as
`Authorization: Bearer T`, header `X-Token: T` or `?token=T`. Every refusal is a 4xx JSON
{"error": ...} and leaves the store unchanged; files are only ever read or written through the
TfodStore (image ids and file names it knows), so no request reaches outside the store folder.
"""
from __future__ import annotations

import collections
import io
import json
import logging
import secrets
import signal
import tempfile
import threading
import time
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.config import LOOPBACK, token_problem
from app.tfod_store import CorruptStore, InvalidBox, StoreError, TfodStore, UnknownClass, UnknownImage, refuse_constant
from app.trainer import Trainer, read_progress

log = logging.getLogger(__name__)

WEB_DIR = Path(__file__).resolve().parent / "web"
MAX_BODY = 1 << 20            # 1 MiB: plenty for the boxes of one image
MAX_IMPORT_BODY = 64 << 20    # 64 MiB: a zipped COCO export with its images
POST_TYPES = ("application/json", "application/zip", "application/x-zip-compressed")


# ---------------------------------------------------------------------------------------------
# live monitor


def tree_snapshot(node: Any) -> dict:
    """A py_trees behaviour (or an already plain dict) -> {name, type, status, message, children}."""
    if isinstance(node, dict):
        return {"name": str(node.get("name", "?")), "type": str(node.get("type", "")),
                "status": str(node.get("status", "INVALID")), "message": str(node.get("message", "")),
                "children": [tree_snapshot(c) for c in node.get("children", [])]}
    status = getattr(node, "status", None)
    return {"name": str(getattr(node, "name", "?")), "type": type(node).__name__,
            "status": getattr(status, "name", str(status)),
            "message": str(getattr(node, "feedback_message", "") or ""),
            "children": [tree_snapshot(c) for c in getattr(node, "children", [])]}


def _detection_tuple(d: Any) -> dict:
    """A models/ Detection (.box, .label, .score) or a (x1, y1, x2, y2, label[, score]) -> dict."""
    if isinstance(d, dict):
        box, label, score = d["box"], d["label"], d.get("score")
    elif hasattr(d, "box"):
        box, label, score = d.box, d.label, getattr(d, "score", None)
    else:
        *box, label = d[:5]
        score = d[5] if len(d) > 5 else None
    return {"box": [float(v) for v in box], "label": str(label), "score": None if score is None else float(score)}


def draw_detections(image: np.ndarray, detections: Iterable[dict]) -> np.ndarray:
    """RGB image with each detection's box and 'label score' drawn on a copy."""
    out = np.ascontiguousarray(image.copy())
    for d in detections:
        x1, y1, x2, y2 = (int(round(v)) for v in d["box"])
        cv2.rectangle(out, (x1, y1), (x2, y2), (0, 255, 0), 2)
        text = d["label"] + ("" if d["score"] is None else f" {d['score']:.2f}")
        cv2.putText(out, text, (x1 + 2, max(12, y1 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 255, 0), 1, cv2.LINE_AA)
    return out


class Monitor:
    """What the running mission shows on /monitor; `update` is thread-safe and cheap (no encoding).

    update(tree=root behaviour or dict, frame=RGB array or drivers Frame, detections=[Detection],
    counters={"clicks": n, "picks": n, ...}); any argument left None keeps its previous value.
    add_point(name, t, value): one point of a strip-chart series (servo error, depth estimate); each
    series keeps its last SERIES_POINTS points.
    """

    SERIES_POINTS = 600

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._tree: dict | None = None
        self._frame: np.ndarray | None = None
        self._frame_stamp: float | None = None
        self._detections: list[dict] = []
        self._counters: dict = {}
        self._seq = 0
        self._updated: float | None = None
        self._jpeg: tuple[int, bytes] | None = None
        self._series: dict[str, collections.deque] = {}

    def add_point(self, name: str, t: float, value: float) -> None:
        with self._lock:
            series = self._series.setdefault(name, collections.deque(maxlen=self.SERIES_POINTS))
            series.append((round(float(t), 3), round(float(value), 4)))

    def update(self, tree: Any = None, frame: Any = None, detections: Iterable[Any] | None = None,
               counters: dict | None = None) -> None:
        snap = tree_snapshot(tree) if tree is not None else None
        dets = [_detection_tuple(d) for d in detections] if detections is not None else None
        image = getattr(frame, "image", frame) if frame is not None else None
        if image is not None and (not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3):
            raise ValueError("monitor frame must be an HxWx3 uint8 RGB array (or a Frame)")
        with self._lock:
            if snap is not None:
                self._tree = snap
            if image is not None:
                self._frame = image
                self._frame_stamp = getattr(frame, "stamp", None)
            if dets is not None:
                self._detections = dets
            if counters is not None:
                self._counters = json.loads(json.dumps(counters, default=str))
            self._seq += 1
            self._updated = time.time()

    def snapshot(self) -> dict:
        with self._lock:
            return {"seq": self._seq, "updated": self._updated, "tree": self._tree, "counters": dict(self._counters),
                    "detections": list(self._detections), "has_frame": self._frame is not None,
                    "frame_stamp": self._frame_stamp,
                    "series": {name: [list(p) for p in points] for name, points in self._series.items()}}

    def frame_jpeg(self) -> bytes | None:
        with self._lock:
            if self._frame is None:
                return None
            if self._jpeg is not None and self._jpeg[0] == self._seq:
                return self._jpeg[1]
            seq, image, dets = self._seq, self._frame, list(self._detections)
        ok, buf = cv2.imencode(".jpg", cv2.cvtColor(draw_detections(image, dets), cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, 85])
        data = buf.tobytes() if ok else b""
        with self._lock:
            self._jpeg = (seq, data)
        return data


# ---------------------------------------------------------------------------------------------
# request bodies


class BoxIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    x1: float
    y1: float
    x2: float
    y2: float
    label: str = Field(max_length=64)
    seconds: float | None = Field(None, ge=0, le=3600)


class AnnotationIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    boxes: list[BoxIn] = Field(max_length=200)
    seconds: float | None = Field(None, ge=0, le=24 * 3600)


class NegativeIn(BaseModel):
    model_config = ConfigDict(extra="forbid")
    seconds: float = Field(0.0, ge=0, le=24 * 3600)


def failure_groups(images: list[dict]) -> dict[int, list[int]]:
    """image id -> ids of all images saved by the same task failure (one `add_failure` call).

    A failure's images are stored together: consecutive ids with the same task, reason, failure
    stamp and detector version. The page shows "image k of n" and the retrain waits for the whole
    failure, so a person judging a Find failure's n views one by one starts one refit, not n.
    """
    groups: dict[int, list[int]] = {}
    run: list[int] = []
    key = prev_id = None
    for image in sorted(images, key=lambda i: i["id"]):
        k = (image.get("task"), image.get("reason"), image.get("stamp"), image.get("detector_version"),
             image.get("camera"))
        if run and (k != key or image["id"] != prev_id + 1):
            run = []
        run.append(image["id"])
        groups[image["id"]] = run
        key, prev_id = k, image["id"]
    return groups


def _host_name(header: str) -> str:
    """'127.0.0.1:8765' -> '127.0.0.1', '[::1]:8765' -> '::1', 'localhost' -> 'localhost'."""
    if header.startswith("["):
        return header[1:].split("]", 1)[0]
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header


def _error(status: int, message: str) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


class _BodyLimit:
    """ASGI middleware: refuse bodies over the limit with 413, by Content-Length or, for chunked
    bodies, by reading at most limit + 1 bytes before the app sees any of it."""

    def __init__(self, app, max_body: int, max_import_body: int, refused: dict[str, int] | None = None):
        self.app, self.max_body, self.max_import_body = app, max_body, max_import_body
        self.refused = refused if refused is not None else {}

    def _too_large(self, limit: int) -> JSONResponse:
        self.refused["413"] = self.refused.get("413", 0) + 1
        return _error(413, f"request body over {limit} bytes")

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        limit = self.max_import_body if scope["path"] == "/api/import" else self.max_body
        headers = dict(scope.get("headers", []))
        length = headers.get(b"content-length")
        if length is not None:
            if not length.isdigit() or int(length) > limit:
                return await self._too_large(limit)(scope, receive, send)
            return await self.app(scope, receive, send)
        if scope["method"] in ("GET", "HEAD"):
            return await self.app(scope, receive, send)
        chunks, seen = [], 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                return
            chunks.append(message.get("body", b""))
            seen += len(chunks[-1])
            if seen > limit:
                return await self._too_large(limit)(scope, receive, send)
            if not message.get("more_body", False):
                break
        body, replayed = b"".join(chunks), False

        async def replay():
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


# ---------------------------------------------------------------------------------------------


def create_app(store: TfodStore, trainer: Trainer | None = None, monitor: Monitor | None = None,
               token: str = "", max_body: int = MAX_BODY, max_import_body: int = MAX_IMPORT_BODY,
               allowed_hosts: list[str] | None = None) -> FastAPI:
    """The FastAPI app of the page, the monitor and the JSON API for one store.

    trainer: started (submit) after every annotation that leaves E with boxes; None = no retrain.
    token: when non-empty every /api/ request must carry it (at least 16 random characters).
    allowed_hosts: Host header values accepted (None: any); a loopback server accepts only
    loopback names, which stops DNS-rebinding pages from reaching the API.
    """
    weak = token_problem("127.0.0.1", token)
    if weak:
        raise ValueError(f"annotation token: {weak}")
    monitor = monitor or Monitor()
    app = FastAPI(title="ClickBot annotation", docs_url=None, redoc_url=None, openapi_url=None)
    app.state.store, app.state.trainer, app.state.monitor = store, trainer, monitor

    refused: dict[str, int] = {}          # status code -> count of refused requests (shown in /api/state)
    app.state.refused = refused

    def refuse(status: int, message: str) -> JSONResponse:
        refused[str(status)] = refused.get(str(status), 0) + 1
        return _error(status, message)

    @app.middleware("http")
    async def _guard(request: Request, call_next):
        if allowed_hosts and _host_name(request.headers.get("host", "")) not in allowed_hosts:
            return refuse(400, "Host header not allowed for this server (it serves loopback only)")
        if request.method == "POST" and request.headers.get("content-type", "").split(";")[0].strip() not in POST_TYPES:
            # a cross-site form can only send "simple" types; JSON/zip force a CORS preflight we never answer
            return refuse(415, "POST bodies must be application/json (or application/zip for /api/import)")
        public = request.url.path in ("/", "/monitor") or request.url.path.startswith("/static/")
        if token and not public:  # the page and its assets hold no data; every /api/ call needs the token
            given = request.headers.get("x-token") or request.query_params.get("token") or ""
            auth = request.headers.get("authorization", "")
            if auth.lower().startswith("bearer "):
                given = auth[7:].strip()
            if not secrets.compare_digest(given.encode(), token.encode()):
                return refuse(401, "missing or wrong token")
        response = await call_next(request)
        if 400 <= response.status_code < 500:
            refused[str(response.status_code)] = refused.get(str(response.status_code), 0) + 1
        response.headers.setdefault("Cache-Control", "no-store")
        response.headers.setdefault("X-Content-Type-Options", "nosniff")
        return response

    @app.exception_handler(StoreError)
    async def _store_error(request: Request, exc: StoreError):
        status = (404 if isinstance(exc, UnknownImage) else 422 if isinstance(exc, (InvalidBox, UnknownClass))
                  else 500 if isinstance(exc, CorruptStore) else 400)
        return _error(status, str(exc))

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException):
        return _error(exc.status_code, str(exc.detail))

    @app.exception_handler(RequestValidationError)
    async def _bad_request(request: Request, exc: RequestValidationError):
        parts = []
        for err in exc.errors()[:5]:
            where = ".".join(str(p) for p in err.get("loc", ()) if p != "body")
            parts.append(f"{where or 'body'}: {err.get('msg')}")
        return _error(422, "; ".join(parts))

    def trainer_progress() -> dict:
        return trainer.progress() if trainer is not None else read_progress(store.root)

    def retrain(reason: str, image_id: int | None = None) -> dict | None:
        """Refit on E, unless E has no box yet or other images of the same failure are still pending
        (the refit then starts when the person has judged the last of them)."""
        if trainer is None:
            return None
        if image_id is not None:
            images = store.images()
            states = {i["id"]: i["state"] for i in images}
            waiting = [i for i in failure_groups(images).get(image_id, []) if states[i] == "pending"]
            if waiting:
                return {**trainer.progress(), "waiting_for": waiting}
        coco, _ = store.examples()
        if not coco["annotations"]:
            return trainer.progress()
        return trainer.submit(reason)

    def pending_with_failure() -> list[dict]:
        images = store.images()
        groups = failure_groups(images)
        states = {i["id"]: i["state"] for i in images}
        out = []
        for image in images:
            if image["state"] != "pending":
                continue
            group = groups[image["id"]]
            image["failure"] = {"first": group[0], "index": group.index(image["id"]) + 1, "count": len(group),
                                "pending": sum(1 for i in group if states[i] == "pending")}
            out.append(image)
        return out

    def page(name: str) -> FileResponse:
        return FileResponse(WEB_DIR / name, media_type="text/html")

    @app.get("/")
    async def index():
        return page("annotate.html")

    @app.get("/monitor")
    async def monitor_page():
        return page("monitor.html")

    @app.get("/api/state")
    def state():
        return {"pending": pending_with_failure(), "classes": store.classes, "counters": store.counters(),
                "allow_new_classes": store.allow_new_classes, "seconds_per_box": store.seconds_per_box,
                "trainer": trainer_progress(), "version": store.version, "refused": dict(refused)}

    @app.get("/api/images/{image_id}")
    def image_entry(image_id: int):
        entry = store.image(image_id)
        entry["boxes"] = [b.__dict__ for b in store.boxes(image_id)]
        return entry

    @app.get("/api/images/{image_id}/png")
    async def image_png(image_id: int):
        return FileResponse(store.image_path(image_id), media_type="image/png")

    @app.post("/api/annotate/{image_id}")
    def annotate(image_id: int, body: AnnotationIn):
        entry = store.annotate(image_id, [b.model_dump() for b in body.boxes], seconds=body.seconds)
        return {"image": entry, "trainer": retrain(f"image {image_id} annotated", image_id),
                "counters": store.counters()}

    @app.post("/api/negative/{image_id}")
    def negative(image_id: int, body: NegativeIn | None = None):
        entry = store.mark_negative(image_id, seconds=(body.seconds if body else 0.0))
        return {"image": entry, "trainer": retrain(f"image {image_id} negative", image_id),
                "counters": store.counters()}

    @app.get("/api/trainer")
    async def trainer_state():
        return trainer_progress()

    @app.post("/api/retrain")
    def retrain_now():
        if trainer is None:
            return _error(409, "this server has no trainer")
        return retrain("requested on the page")

    @app.get("/api/export.json")
    def export_json(states: str = "pending,annotated,negative"):
        return store.export_coco([s for s in states.split(",") if s])

    @app.get("/api/export.zip")
    def export_zip(states: str = "pending,annotated,negative"):
        coco = store.export_coco([s for s in states.split(",") if s])
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
            for image in coco["images"]:
                z.write(store.image_path(image["id"]), f"images/{image['file_name']}")
                image["file_name"] = f"images/{image['file_name']}"
            z.writestr("annotations.json", json.dumps(coco, indent=1))
        return Response(buf.getvalue(), media_type="application/zip",
                        headers={"Content-Disposition": 'attachment; filename="tfod_coco.zip"'})

    @app.post("/api/import")
    async def import_coco(request: Request, task: str = "find", negatives: bool = False):
        raw = await request.body()
        kind = request.headers.get("content-type", "").split(";")[0].strip()
        if kind == "application/json":
            try:
                coco = json.loads(raw, parse_constant=refuse_constant)
            except (ValueError, UnicodeDecodeError) as exc:
                return _error(400, f"COCO import: body is not JSON: {exc}")
            if not isinstance(coco, dict):      # never a path: an import reads only what was uploaded
                return _error(400, "COCO import: the body must be a COCO JSON object, "
                                   f"got a JSON {type(coco).__name__}")
            counts = await run_in_threadpool(store.import_coco, coco, None, task=task, negatives=negatives)
        elif kind in ("application/zip", "application/x-zip-compressed"):
            counts = await run_in_threadpool(_import_zip, store, raw, task, negatives)
        else:
            return _error(415, "import takes application/json (COCO for images already in the store) "
                               "or application/zip (annotations.json + images/)")
        return {"imported": counts, "trainer": await run_in_threadpool(retrain, "COCO import"),
                "counters": store.counters()}

    @app.get("/api/monitor")
    def monitor_state():
        snap = monitor.snapshot()
        snap["store"] = store.counters()
        snap["trainer"] = trainer_progress()
        return snap

    @app.get("/api/monitor/frame.jpg")
    def monitor_frame():
        data = monitor.frame_jpeg()
        if data is None:
            return _error(404, "no frame published yet")
        return Response(data, media_type="image/jpeg")

    app.mount("/static", StaticFiles(directory=WEB_DIR), name="static")
    app.add_middleware(_BodyLimit, max_body=max_body, max_import_body=max_import_body, refused=refused)
    return app


def _import_zip(store: TfodStore, raw: bytes, task: str, negatives: bool) -> dict:
    """Unpack a COCO zip (Label Studio / CVAT layout) into a temp folder, refusing unsafe names."""
    try:
        archive = zipfile.ZipFile(io.BytesIO(raw))
    except zipfile.BadZipFile as exc:
        raise StoreError(f"COCO import: not a zip file: {exc}") from None
    # unpacked inside the store folder (removed after): no endpoint touches files outside the store
    with archive, tempfile.TemporaryDirectory(prefix=".import-", dir=store.root) as tmp:
        root = Path(tmp).resolve()
        total = 0
        json_names = []
        for info in archive.infolist():
            name = info.filename
            if any(ord(ch) < 32 for ch in name):
                raise StoreError(f"COCO import: control character in the file name {name!r} in the zip")
            target = (root / name).resolve()
            escapes = ".." in Path(name.replace("\\", "/")).parts or not target.is_relative_to(root)
            if name.startswith(("/", "\\")) or escapes:
                raise StoreError(f"COCO import: unsafe file name {name!r} in the zip")
            total += info.file_size
            if total > 4 * MAX_IMPORT_BODY:
                raise StoreError("COCO import: zip expands to too much data")
            if name.endswith(".json"):
                json_names.append(name)
        if len(json_names) != 1:
            raise StoreError(f"COCO import: the zip must hold exactly one .json COCO file, found {len(json_names)}")
        try:
            archive.extractall(root)
        except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError) as exc:
            raise StoreError(f"COCO import: a damaged zip: {exc}") from None
        return store.import_coco_file(root / json_names[0], task=task, negatives=negatives)


# ---------------------------------------------------------------------------------------------


class AnnotationServer:
    """A running server (uvicorn in a background thread): url, monitor, trainer, stop()."""

    def __init__(self, server, thread: threading.Thread, url: str, monitor: Monitor, trainer: Trainer | None,
                 owns_trainer: bool):
        self._server, self._thread = server, thread
        self.url, self.monitor, self.trainer = url, monitor, trainer
        self._owns_trainer = owns_trainer

    def stop(self, timeout: float = 10.0) -> None:
        self._server.should_exit = True
        self._thread.join(timeout)
        if self._owns_trainer and self.trainer is not None:
            self.trainer.close()

    def __enter__(self) -> AnnotationServer:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _check_exposure(host: str, token: str) -> None:
    problem = token_problem(host, token)
    if problem:
        raise ValueError(f"annotation server on {host!r}: the token (annotation.token): {problem}")


def start_server(store: TfodStore, *, host: str = "127.0.0.1", port: int = 8765, token: str = "",
                 trainer: Trainer | None = None, monitor: Monitor | None = None, cfg=None,
                 startup_timeout: float = 10.0) -> AnnotationServer:
    """Serve the page + monitor for `store` from a background thread; returns once it accepts requests.

    trainer: the mission's Trainer (shared, so page submits and mission refits are one job);
    None with cfg given builds one on the project's detector, checkpoints in <store>/checkpoints
    (closed by stop()); None without cfg: no retrain (the page shows <store>/trainer.json).
    port=0 picks a free port (see .url). cfg (the Config) supplies annotation.token when token is "".
    """
    import uvicorn

    token = token or (cfg.annotation.token if cfg is not None else "")
    _check_exposure(host, token)
    owns = False
    if trainer is None and cfg is not None:
        from app.trainer import detector_fit
        trainer = Trainer(store, store.root / "checkpoints", detector_fit(cfg))  # the mission's layout
        owns = True
    monitor = monitor or Monitor()
    hosts = list(LOOPBACK) if host in LOOPBACK else None
    app = create_app(store, trainer, monitor, token=token, allowed_hosts=hosts)
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False, lifespan="off")
    server = uvicorn.Server(config)
    thread = threading.Thread(target=server.run, name="annotation-server", daemon=True)
    thread.start()
    deadline = time.monotonic() + startup_timeout
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            server.should_exit = True
            raise RuntimeError(f"annotation server did not start on {host}:{port} "
                               "(port in use? see the uvicorn error above)")
        time.sleep(0.02)
    bound = server.servers[0].sockets[0].getsockname()[1] if port == 0 else port
    shown = f"[{host}]" if ":" in host else host
    url = f"http://{shown}:{bound}/" + (f"?token={token}" if token else "")
    log.info("annotation page at %s (monitor at %smonitor)", url, url.split("?")[0])
    return AnnotationServer(server, thread, url, monitor, trainer, owns)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(args, cfg) -> int:
    """`clickbot annotate --store DIR [--host H] [--port N] [--no-train]`: serve until Ctrl-C or SIGTERM."""
    signal.signal(signal.SIGTERM, _interrupt)
    host = args.host or cfg.annotation.host
    port = args.port if args.port is not None else cfg.annotation.port
    try:
        _check_exposure(host, cfg.annotation.token)
    except ValueError as exc:
        print(f"clickbot annotate: {exc}")
        return 2
    store = TfodStore(args.store or cfg.tfod.store_dir, seconds_per_box=cfg.tfod.seconds_per_box,
                      allow_new_classes=cfg.annotation.allow_new_classes)
    server = start_server(store, host=host, port=port, cfg=None if args.no_train else cfg,
                          token=cfg.annotation.token)
    print(f"annotation page: {server.url}\nlive monitor:    {server.url.split('?')[0]}monitor", flush=True)
    try:
        while server._thread.is_alive():
            server._thread.join(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    return 0
