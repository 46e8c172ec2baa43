"""The clock of a `stepped` simulator, run by its driver: time moves only when the application is done.

A realtime simulator, like a robot, goes on while the application thinks: a loaded machine sees
fewer frames, reacts later and the same seed becomes a different mission. A stepped simulator
(`sim.mode: stepped`, sim_driver/README.md) advances only by `sim/step`, and `SimClock` asks for
the next step only when the application has finished reacting to what arrived:

1. step the simulator until it publishes (the next joint state or frame; at most `tick_steps`
   physics steps), so the application never sees the world in the middle of a step;
2. wait until what the step published has arrived (the step's reply names the stamps), then hand
   it to the application all at once (the driver holds joint states, odometry and images until then:
   whoever wakes sees one whole instant, never new joints with the last odometry or frame);
3. wait until the application is quiescent: no job in the event loop's default executor (the
   detector, the scorer and the store run there through `asyncio.to_thread`), nothing held, and
   `settle_yields` passes of the event loop in which nothing new was submitted; then go to 1.

So every frame is seen, every detection finishes and every command is sent before the world
moves on: the robot sees at the camera's rate in robot time, and the same scene and seed give the
same mission on an idle or a busy machine. `hold()` stops the clock while the application does
work that the robot would wait for (a TFOD update), so that wall time is not robot time. The main
job runs realtime, like a robot; this is the benchmarks' mode.
"""
from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import logging
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

SETTLE_YIELDS = 30      # event-loop passes without new work that count as quiescent


class CountingExecutor(concurrent.futures.ThreadPoolExecutor):
    """A ThreadPoolExecutor that knows how many of its jobs are unfinished and how many it took.

    A job counts as finished only after its future's result is set, and so after asyncio has
    queued the awaiting coroutine's wake-up: once `in_flight` is 0, every result is on its way."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._count_lock = threading.Lock()
        self.in_flight = 0
        self.submitted = 0

    def submit(self, fn, /, *args, **kwargs):
        outer: concurrent.futures.Future = concurrent.futures.Future()

        def job():
            try:
                if outer.set_running_or_notify_cancel():
                    try:
                        result = fn(*args, **kwargs)
                    except BaseException as exc:
                        outer.set_exception(exc)
                    else:
                        outer.set_result(result)
            finally:
                with self._count_lock:
                    self.in_flight -= 1

        with self._count_lock:
            self.in_flight += 1
            self.submitted += 1
        try:
            super().submit(job)
        except BaseException:
            with self._count_lock:
                self.in_flight -= 1
            raise
        return outer


class SimClock:
    """Steps a stepped simulator whenever the application on this event loop is quiescent.

    step: blocking call that sends one `sim/step` request (n physics steps; republish: the state and
    frames of now again) and returns its reply (a dict);
    arrived: the stamp that arrived last on a stream ('state', 'hand', 'head'), None for none or for
    a stream this driver does not read; release: hands what arrived to the application, all at once
    (the driver holds it until then); timeout_s: how long a step and its data may take.
    """

    def __init__(self, step: Callable[..., dict], arrived: Callable[[str], float | None], release: Callable[[], None],
                 tick_steps: int, timeout_s: float, settle_yields: int = SETTLE_YIELDS):
        if tick_steps < 1:
            raise ValueError(f"tick_steps must be >= 1, got {tick_steps}")
        self.step = step
        self.arrived = arrived
        self.release = release
        self.tick_steps = tick_steps
        self.timeout_s = timeout_s
        self.settle_yields = settle_yields
        self.ticks = 0
        self.error: BaseException | None = None
        self._holds = 0
        self._released: asyncio.Event | None = None
        self._executor: CountingExecutor | None = None
        self._stepper = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="sim-clock")
        self._task: asyncio.Task | None = None

    # -- lifecycle ---------------------------------------------------------------------------
    async def start(self, ready: Callable[[], bool], timeout_s: float) -> None:
        """Take over the running loop's default executor (so that its jobs are counted), wait until
        `ready()` (the driver has had every stream once), then step from here on.

        The paused simulator published its first state and frames before the driver subscribed, so
        it is asked to publish them again, without any time passing, until they arrive; TimeoutError
        after `timeout_s`."""
        loop = asyncio.get_running_loop()
        self._executor = CountingExecutor(thread_name_prefix="asyncio")
        loop.set_default_executor(self._executor)
        self._released = asyncio.Event()
        self._released.set()
        deadline = time.monotonic() + timeout_s
        while not ready():
            if time.monotonic() > deadline:
                raise TimeoutError(f"no state and frames from the stepped simulator within {timeout_s:g} s")
            await loop.run_in_executor(self._stepper, lambda: self.step(0, republish=True))
            await asyncio.sleep(0.05)
            self.release()
        self._task = loop.create_task(self._run(), name="sim-clock")

    async def stop(self) -> None:
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._stepper.shutdown(wait=False, cancel_futures=True)

    # -- holding -----------------------------------------------------------------------------
    @property
    def held(self) -> bool:
        return self._holds > 0

    @contextlib.asynccontextmanager
    async def hold(self):
        """The clock stands still inside this block (nested holds count)."""
        self._holds += 1
        self._released.clear()
        try:
            yield
        finally:
            self._holds -= 1
            if self._holds == 0:
                self._released.set()

    # -- stepping ----------------------------------------------------------------------------
    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            while True:
                await self._quiescent()
                reply = await loop.run_in_executor(self._stepper, self.step, self.tick_steps)
                self.ticks += 1
                await self._arrival(reply.get("published") or {})
                self.release()
        except asyncio.CancelledError:
            raise
        except BaseException as exc:      # the application's own waits then time out and say so
            self.error = exc
            log.error("the simulator's clock stopped: %s", exc)

    async def _arrival(self, published: dict) -> None:
        """Until every stream the driver reads has brought the stamp the step published last."""
        deadline = time.monotonic() + self.timeout_s
        for stream, stamp in published.items():
            while stamp is not None:
                got = self.arrived(stream)
                if got is None or got >= stamp - 1e-9:
                    break
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{stream} stamped {stamp:.3f} published but not received within "
                                       f"{self.timeout_s:g} s (latest {got:.3f})")
                await asyncio.sleep(0.0005)

    async def _quiescent(self) -> None:
        ex = self._executor
        while True:
            if self._holds:
                await self._released.wait()
                continue
            if ex.in_flight:
                await asyncio.sleep(0.001)
                continue
            submitted = ex.submitted
            for _ in range(self.settle_yields):
                await asyncio.sleep(0)
            if not self._holds and not ex.in_flight and ex.submitted == submitted:
                return


