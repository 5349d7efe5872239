"""A reconstruction on a worker thread: the fit runs there (it releases the GIL), the main thread
polls it and writes the scene. No `bpy` call happens off the main thread."""
from __future__ import annotations

import threading

import grammar


class FitJob:
    """Fits a track on a thread. poll() tells where it is; cancel() asks it to stop at the next
    optimiser iteration; once done, `result` holds the FitResult or `error` the exception."""

    def __init__(self, joints, fps: float, *, prior: str, ground, quality: str):
        self._args = dict(fps=fps, prior=prior, ground=ground, quality=quality)
        self._options = grammar.api.fit_options(quality)
        self._joints = joints
        self._cancel = threading.Event()
        self._lock = threading.Lock()
        self._report = None
        self.result = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="grammar-fit", daemon=True)

    def start(self) -> "FitJob":
        self._thread.start()
        return self

    def _progress(self, report: dict) -> bool:
        with self._lock:
            self._report = dict(report)
        return not self._cancel.is_set()

    def _run(self) -> None:
        try:
            result = grammar.fit_joints3d(self._joints, progress=self._progress, cancel=self._cancel, **self._args)
            self.result = None if result.cancelled else result
        except BaseException as e:  # reported on the main thread
            self.error = e

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancelled(self) -> bool:
        return self._cancel.is_set()

    @property
    def done(self) -> bool:
        return not self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return self.done

    def poll(self) -> tuple[float, str]:
        """(fraction done, what it is doing) for a progress bar and the status bar."""
        with self._lock:
            report = self._report
        if report is None:
            return 0.0, "starting"
        return grammar.api.progress_fraction(report, self._options), grammar.api.describe_progress(report)
