"""A Ctrl-C after a command's results are complete (hjvin.core.finished): noted, said in one
line at the end, never a traceback, a rewritten record or a silent death in Python's exit."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from hjvin import config as C
from hjvin.core import finished


def test_a_ctrl_c_after_the_results_is_said_in_one_line_at_the_end(tmp_path, capsys):
    record = tmp_path / "metrics.json"
    with pytest.raises(SystemExit) as stopped, C.interruptible():
        finished.results_complete(record)
        os.kill(os.getpid(), signal.SIGINT)  # noted: the lines after it still run
        reached = True
    assert reached and stopped.value.code == 130
    assert capsys.readouterr().err == (
        f"error: interrupted by SIGINT after the results were complete: they are in {record}\n")
    with pytest.raises(KeyboardInterrupt):  # as a sweep's next job would: the noted one raised
        finished.reopen()


def test_a_sweeps_next_job_gets_its_ctrl_c_back_and_a_noted_one_is_raised(tmp_path):
    finished.results_complete(tmp_path / "metrics.json")
    os.kill(os.getpid(), signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        finished.reopen()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    assert finished.late_interrupt() is None
    finished.reopen()  # nothing noted: nothing raised


SCRIPT = """
import atexit, sys, time
from hjvin.core.finished import results_complete


class SlowTeardown:  # like torch's and numba's: seconds of exit after the atexit callbacks
    def __del__(self):
        time.sleep(3)


keep = SlowTeardown()
atexit.register(lambda: print("exiting", flush=True))
results_complete(sys.argv[1])
"""


def test_a_ctrl_c_during_pythons_exit_does_not_kill_a_finished_command(tmp_path):
    # Python's exit gives SIGINT back to SIG_DFL before its modules are torn down: without the
    # fix a Ctrl-C there killed the command (exit -2), its results complete, without a word
    child = subprocess.Popen([sys.executable, "-c", SCRIPT, str(tmp_path / "m.json")],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline() == "exiting\n"
    time.sleep(1.0)  # in the teardown
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=60)
    assert child.returncode == 0 and err == ""


CLAIMED = """
import os, signal, sys, time
from hjvin import config as C
from hjvin.reporting.run_folder import TRAINING, claim
with C.interruptible():
    claim(sys.argv[1], TRAINING)
    os.kill(os.getpid(), signal.SIGTERM)  # before any entry point's own handler
    time.sleep(30)
"""


def test_a_sigterm_before_the_run_starts_leaves_no_claimed_folder(tmp_path):
    # second probe round, N7: a SIGTERM in an evaluation's first 0.3 s killed it silently and left
    # its folder holding a .lock
    folder = tmp_path / "run"
    done = subprocess.run([sys.executable, "-c", CLAIMED, str(folder)], capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 143, done.stderr
    assert done.stderr == "error: interrupted by SIGTERM\n"
    assert not folder.exists()
