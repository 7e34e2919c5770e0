"""Where the global guide's work runs: inline (the sans-IO core, tests) or in one worker thread.

The daemon's control loop must not stop for the guide: the first job of a new geometry builds
the free region and the visibility graph (a quarter of a second at 1000 obstacles), and each
route is a Dijkstra search. ``ThreadGuideRunner`` runs one ``GuideJob`` at a time in a worker
thread (shapely and scipy release the GIL in their C loops); the loop only hands jobs over and
takes finished results at the next tick.
"""

from __future__ import annotations

import logging
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Protocol

from companion.geometry.guide import GuideJob, GuideResult

log = logging.getLogger("companion.guide")

GUIDE_THREAD_NAME = "guide"


class GuideRunner(Protocol):
    """Runs GuideJobs; one at a time."""

    @property
    def busy(self) -> bool:
        """True while a job is running or its result has not been taken."""
        ...

    def submit(self, job: GuideJob) -> None:
        """Start ``job`` (only when not busy)."""
        ...

    def poll(self) -> GuideResult | None:
        """The finished job's result, once; None while running or idle."""
        ...

    def close(self) -> None:
        """Stop taking jobs; a running one is abandoned."""
        ...


class InlineGuideRunner:
    """Runs each job at once, in the caller's thread (deterministic: the sans-IO core's runner)."""

    def __init__(self) -> None:
        self._done: GuideResult | None = None

    @property
    def busy(self) -> bool:
        """True until the result of the last job is taken."""
        return self._done is not None

    def submit(self, job: GuideJob) -> None:
        """Run ``job`` now."""
        self._done = _run(job)

    def poll(self) -> GuideResult | None:
        """The last job's result, once."""
        out, self._done = self._done, None
        return out

    def close(self) -> None:
        """Nothing to stop."""
        self._done = None


class ThreadGuideRunner:
    """Runs each job in one worker thread; the loop polls for the result each tick."""

    def __init__(self) -> None:
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=GUIDE_THREAD_NAME)
        self._future: Future[GuideResult | None] | None = None

    @property
    def busy(self) -> bool:
        """True while a job runs or its result waits to be taken."""
        return self._future is not None

    def submit(self, job: GuideJob) -> None:
        """Hand ``job`` to the worker."""
        self._future = self._pool.submit(_run, job)

    def poll(self) -> GuideResult | None:
        """The finished job's result, once; None while it runs."""
        fut = self._future
        if fut is None or not fut.done():
            return None
        self._future = None
        return fut.result()

    def close(self) -> None:
        """Abandon a running job and stop the worker without waiting for it."""
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._future = None


def _run(job: GuideJob) -> GuideResult | None:
    """Run ``job``; a failure is logged in one line and costs only this job's routes."""
    try:
        return job.run()
    except Exception as exc:  # a bad geometry must not stop the control loop
        log.warning("global guide: job failed (%s: %s); APF alone for these vehicles",
                    type(exc).__name__, exc)
        return None
