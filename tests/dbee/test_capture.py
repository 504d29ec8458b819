"""CapturedCall: eager first, recorded second, replayed after; a function that cannot be captured stays eager."""

import numpy as np
import pytest
import warp as wp

from dbee.capture import CapturedCall


@wp.kernel
def _add_one(x: wp.array(dtype=float)):
    i = wp.tid()
    x[i] = x[i] + 1.0


def test_eager_then_recorded_then_replayed(device):
    x = wp.zeros(3, dtype=float, device=device)
    call = CapturedCall(lambda: wp.launch(_add_one, dim=3, inputs=[x], device=device), wp.get_device(device))
    call()
    assert not call.captured and np.all(x.numpy() == 1.0)
    call()  # recorded, then launched once: the recording itself does not run the kernel
    assert call.captured and np.all(x.numpy() == 2.0)
    setup = call.setup_seconds  # the eager call and the capture are timed, replays are not
    assert setup > 0.0
    for _ in range(3):
        call()
    assert np.all(x.numpy() == 5.0) and call.setup_seconds == setup


def test_disabled_stays_eager(device):
    x = wp.zeros(2, dtype=float, device=device)
    call = CapturedCall(lambda: wp.launch(_add_one, dim=2, inputs=[x], device=device), wp.get_device(device),
                        enabled=False)  # fmt: skip
    for _ in range(3):
        call()
    assert not call.captured and np.all(x.numpy() == 3.0)


def test_a_failing_capture_falls_back_to_eager_with_a_warning(device):
    x = wp.zeros(2, dtype=float, device=device)
    state = {"calls": 0}

    def fn():
        state["calls"] += 1
        if state["calls"] == 2:  # the recording attempt
            raise RuntimeError("a host read inside the capture")
        wp.launch(_add_one, dim=2, inputs=[x], device=device)

    call = CapturedCall(fn, wp.get_device(device), name="probe")
    call()
    with pytest.warns(UserWarning, match="probe: graph capture failed"):
        call()
    call()
    assert not call.captured and not call.enabled and np.all(x.numpy() == 3.0)
