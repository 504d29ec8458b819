"""dbee.deploy.link: SIGTERM handled as Ctrl-C, including the case where the interrupt is lost."""

from __future__ import annotations

import os
import signal
import sys

import pytest

from dbee.deploy.link import sigterm_as_interrupt

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="SIGTERM cannot be sent to oneself on Windows")


class _SignalsWhileFinalised:
    """An object whose finaliser receives SIGTERM, as a Warp array's ``__del__`` did in CI (stop 43)."""

    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(1000):  # bytecodes, so that the handler runs inside the finaliser
            pass


def test_sigterm_raises_keyboard_interrupt_and_sets_the_flag():
    with sigterm_as_interrupt() as stop:
        assert not stop()
        with pytest.raises(KeyboardInterrupt, match="SIGTERM"):
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):
                pass
        assert stop()
        os.kill(os.getpid(), signal.SIGTERM)  # a second one is ignored: closing cannot be cut short
        for _ in range(1000):
            pass
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL or callable(signal.getsignal(signal.SIGTERM))


def test_an_interrupt_lost_in_a_finaliser_still_stops_the_loop(monkeypatch):
    """Python reports "Exception ignored in __del__" and drops the KeyboardInterrupt; the flag is what the
    runtime's and the vehicle's loops poll, so they stop anyway."""
    lost = []
    monkeypatch.setattr(sys, "unraisablehook", lambda report: lost.append(report.exc_type))
    with sigterm_as_interrupt() as stop:
        cycles = 0
        while not stop():
            cycles += 1
            if cycles == 3:
                _SignalsWhileFinalised()  # created and finalised at once; its interrupt is lost
            assert cycles < 10, "the loop ran on after SIGTERM"
    assert cycles == 3
    assert lost == [KeyboardInterrupt]
