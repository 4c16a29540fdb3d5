"""Stopping a long loop cleanly on SIGINT (Ctrl-C) or SIGTERM (``kill``, a scheduler's pre-emption).

A :class:`StopRequest` turns the signal into a flag that the loop reads at its next safe point: a trainer
finishes the iteration, writes a checkpoint and returns, so ``--resume`` loses nothing; the flight runtime
sends its holds. With ``abort_on_repeat`` a second signal acts as it would have without the request (Ctrl-C
raises ``KeyboardInterrupt``, SIGTERM ends the process), for a loop that hangs.

The request replaces a signal the process inherited as ignored as well: a non-interactive shell starts its
background jobs (``nohup cmd &``) with SIGINT ignored, and ``kill -INT PID`` should still stop them cleanly.
Under ``torchrun`` each worker runs in a session of its own and the launcher passes one SIGINT or SIGTERM to
every worker, then waits 30 s before it kills them, which leaves time for an iteration and a checkpoint.
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from types import FrameType

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopRequest:
    """Context manager: while active, the first SIGINT or SIGTERM sets :attr:`signal` instead of stopping."""

    def __init__(
        self,
        what: str = "stopping at the next safe point",
        *,
        abort_on_repeat: bool = True,
        on_request: Callable[[], None] | None = None,
    ) -> None:
        self.what, self.abort_on_repeat, self.on_request = what, abort_on_repeat, on_request
        self.signal: str | None = None  # the name of the signal that asked, e.g. "SIGTERM"
        self._previous: dict[int, object] = {}

    def __bool__(self) -> bool:
        return self.signal is not None

    @property
    def exit_code(self) -> int:
        """The shell's code for a process ended by the signal (128 + its number); 0 if none asked."""
        return 128 + int(signal.Signals[self.signal]) if self.signal else 0

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():  # Python handles signals there only
            self._previous = {sig: signal.signal(sig, self._handle) for sig in SIGNALS}
        return self

    def __exit__(self, *exc: object) -> None:
        self._restore()

    def _restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if self.signal is not None:
            if self.abort_on_repeat:
                self._restore()
                signal.raise_signal(signum)  # the handler it had before: KeyboardInterrupt, or the end
            return
        self.signal = name
        again = f" (send {name} again to stop at once)" if self.abort_on_repeat else ""
        print(f"\n{name}: {self.what}{again}", file=sys.stderr, flush=True)
        if self.on_request is not None:
            self.on_request()
