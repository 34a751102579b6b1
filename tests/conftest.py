"""Suite-wide test settings.

The tests step tiny tensors thousands of times; on a 2-core machine intra-op threads only add
wake-up latency (a 2x2 Cholesky took milliseconds with 2 threads, microseconds with 1), so the
whole session runs with one torch thread (module-scoped fixtures included) and the previous
setting is restored at the end. Library code never changes the thread count itself.
"""
import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


@pytest.fixture
def crash_after(monkeypatch):
    """``crash_after(when)``: make the next run crash like a killed process. ``Run.save`` records
    each checkpoint's step in the returned list; after ``Run.scalars`` has written a log point for
    which ``when(saved_steps, step, values)`` is true, the writer is flushed (the events past the
    checkpoint are on disk, the worst case of a real kill) and ``KeyboardInterrupt`` is raised.
    ``monkeypatch.undo()`` restores both methods before the resume."""
    from torch_aif.experiments import runs

    def install(when):
        real_save, real_scalars, saved = runs.Run.save, runs.Run.scalars, []

        def save(self, state):
            real_save(self, state)
            saved.append(state["step"])

        def scalars(self, step, values):
            real_scalars(self, step, values)
            if when(saved, step, values):
                self.writer.flush()
                raise KeyboardInterrupt("simulated crash")
        monkeypatch.setattr(runs.Run, "save", save)
        monkeypatch.setattr(runs.Run, "scalars", scalars)
        return saved
    return install
