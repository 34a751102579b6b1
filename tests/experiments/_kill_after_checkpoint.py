"""``python tests/experiments/_kill_after_checkpoint.py N SCRIPT [ARGS...]``: run the experiment
script ``SCRIPT`` with ``ARGS``, and send this process SIGKILL right after its N-th checkpoint
was written (``Run.save`` returned), so a test kills a real run at a known point instead of
racing a poll against the run's end. SIGKILL runs no ``finally``/``atexit`` handlers: the run
dir is left exactly as a killed run leaves it.
"""
import os
import runpy
import signal
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))   # this checkout's torch_aif, as the train/ scripts do

from torch_aif.experiments import runs  # noqa: E402

n_kill, script, args = int(sys.argv[1]), sys.argv[2], sys.argv[3:]
_real_save, _saved = runs.Run.save, []


def _save_then_die(self, state):
    _real_save(self, state)
    _saved.append(int(state["step"]))
    if len(_saved) == n_kill:
        os.kill(os.getpid(), signal.SIGKILL)


runs.Run.save = _save_then_die
sys.argv = [script, *args]
runpy.run_path(script, run_name="__main__")
