"""A reconstruction on a worker thread: the fit runs there (it releases the GIL), the main thread
polls it and writes the scene. No `bpy` call happens off the main thread."""
from __future__ import annotations

import threading

import grammar


class FitJob:
    """Runs a prepared fit (api.prepare) on a thread. poll() tells where it is; cancel() asks it to
    stop at the next optimiser iteration; once done, `result` holds the FitResult (None when
    cancelled) or `error` the exception."""

    def __init__(self, fit):
        self._fit = fit
        self._options = fit.options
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
            self.result = self._fit.run(progress=self._progress, cancel=self._cancel)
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
