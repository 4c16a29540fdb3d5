"""StopRequest: the first SIGINT/SIGTERM becomes a flag, a repeat acts as before, handlers are put back."""

from __future__ import annotations

import signal
import threading

import pytest

from fly360.stopping import StopRequest


@pytest.fixture
def default_sigint():
    """Ctrl-C raising KeyboardInterrupt, whatever the test runner inherited (a background job ignores it)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_first_signal_asks_to_stop_and_a_repeat_interrupts_as_before(default_sigint, capsys) -> None:
    with StopRequest("writing a checkpoint") as stop:
        assert not stop and stop.exit_code == 0
        signal.raise_signal(signal.SIGINT)
        assert stop and stop.signal == "SIGINT" and stop.exit_code == 130
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert "SIGINT: writing a checkpoint (send SIGINT again" in capsys.readouterr().err


def test_without_abort_a_repeat_is_absorbed_and_the_callback_runs_once() -> None:
    before = signal.getsignal(signal.SIGTERM)
    calls = []
    with StopRequest(abort_on_repeat=False, on_request=lambda: calls.append(1)) as stop:
        signal.raise_signal(signal.SIGTERM)
        signal.raise_signal(signal.SIGTERM)  # would end the process if it reached the default action
        assert (stop.signal, stop.exit_code, calls) == ("SIGTERM", 143, [1])
    assert signal.getsignal(signal.SIGTERM) is before


def test_outside_the_main_thread_no_handler_is_installed() -> None:
    seen = {}

    def worker() -> None:
        with StopRequest():
            seen["handler"] = signal.getsignal(signal.SIGTERM)

    before = signal.getsignal(signal.SIGTERM)
    thread = threading.Thread(target=worker)
    thread.start()
    thread.join()
    assert seen["handler"] is before
