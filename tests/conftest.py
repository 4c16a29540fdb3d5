"""Shared test settings and fixtures."""

import signal

import pytest
import torch
from hypothesis import settings

# Property tests check values, never time: on a loaded 2-core machine one example can take far longer than
# hypothesis's default 200 ms deadline.
settings.register_profile("fly360", deadline=None)
settings.load_profile("fly360")


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """One intra-op thread: the small tensors of these tests gain nothing from more, and on a shared 2-core
    machine OpenMP hand-offs between threads stall them badly."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def signal_after_iteration(monkeypatch):
    """``signal_after_iteration(TrainerClass, n)``: each trainer of the class sends itself SIGTERM at the end of
    its iteration ``n``, as ``kill PID`` would mid-run. ``monkeypatch.undo()`` stops it."""

    def install(trainer_class: type, iteration: int) -> None:
        step = trainer_class.train_iteration

        def train_iteration(self):
            row = step(self)
            if self.iteration == iteration:
                signal.raise_signal(signal.SIGTERM)
            return row

        monkeypatch.setattr(trainer_class, "train_iteration", train_iteration)

    return install
