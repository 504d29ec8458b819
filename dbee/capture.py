"""Replaying a fixed sequence of Warp launches as a graph (CUDA graph on a GPU, Warp's recorded APIC graph on
a CPU): the cure for launch-bound loops such as a differentiable control step of 400 physics steps.

:class:`CapturedCall` wraps a Python function that only launches kernels on arrays whose addresses never
change. Its first call runs the function eagerly (kernels compile, lazy buffers are allocated), its second
records it with ``wp.ScopedCapture`` and launches the recording, and later calls only launch the recording.
A function that cannot be captured (a host read, an allocation the device refuses inside a capture) falls
back to eager calls with a warning, so a capture problem costs speed, not correctness.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable

import warp as wp


class CapturedCall:
    """``fn()`` replayed as a graph on ``device`` from its second call on (``enabled=False``: always eager).

    ``fn`` must read and write the same arrays every call, and anything it returns is ignored: the graph
    replays only launches and copies, not the Python around them.
    """

    def __init__(self, fn: Callable[[], None], device: wp.context.Device, enabled: bool = True, name: str = "") -> None:
        self.fn, self.device, self.enabled, self.name = fn, device, enabled, name or getattr(fn, "__name__", "call")
        self.calls = 0
        self.graph = None
        # [s] wall time of the eager first call and of the capturing second one, each up to a device sync:
        # what setting the graph up cost beyond replays (a start-up cost worth knowing on a 10-minute call)
        self.setup_seconds = 0.0

    @property
    def captured(self) -> bool:
        """True once the calls replay a recorded graph."""
        return self.graph is not None

    def __call__(self) -> None:
        self.calls += 1
        if self.graph is not None:
            wp.capture_launch(self.graph)
            return
        if not self.enabled:
            self.fn()
            return
        started = time.perf_counter()
        try:
            self._first_or_capture()
        finally:
            wp.synchronize_device(self.device)  # only on the first two calls: a replay stays asynchronous
            self.setup_seconds += time.perf_counter() - started

    def _first_or_capture(self) -> None:
        if self.calls == 1:
            self.fn()
            return
        try:
            with wp.ScopedCapture(device=self.device) as capture:
                self.fn()
        except Exception as error:  # noqa: BLE001 - any capture failure falls back to eager calls
            warnings.warn(f"{self.name}: graph capture failed ({error}); running it eagerly", stacklevel=2)
            self.enabled = False
            self.fn()
            return
        self.graph = capture.graph
        wp.capture_launch(self.graph)
