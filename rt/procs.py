"""Stage processes: start one (``python -m rt.runner`` with its spec on stdin), stop many.

Each stage runs in its own session (``start_new_session``), so a terminal's Ctrl-C reaches
only the supervisor, which then stops the stages in order; the child inherits the parent's
import path (``PYTHONPATH``) so it imports exactly the code the supervisor runs.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

#: Thread-pool sizes every stage starts with (unless the environment sets them): OpenCV,
#: OpenMP and the BLAS numpy links (see rt.runner, "Threads").
THREAD_VARS = ("OPENCV_FOR_THREADS_NUM", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
               "MKL_NUM_THREADS")
#: Seconds a stage gets to close (flush a recording, write a BVH) after SIGTERM.
STOP_GRACE_S = 3.0


def spawn_stage(spec_json: str) -> subprocess.Popen:
    env = dict(os.environ)
    paths = [p or os.getcwd() for p in sys.path if p == "" or Path(p).is_dir()]
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    for var in THREAD_VARS:  # stages share the cores: one thread per pool (rt.runner)
        env.setdefault(var, "1")
    proc = subprocess.Popen([sys.executable, "-m", "rt.runner"], stdin=subprocess.PIPE,
                            env=env, start_new_session=True)
    try:
        proc.stdin.write(spec_json.encode())
        proc.stdin.close()
    except BrokenPipeError:
        pass  # it died at once; the supervisor's watch loop sees it
    return proc


def stop_all(procs: Sequence[subprocess.Popen], grace_s: float = STOP_GRACE_S) -> None:
    """SIGTERM every live process, SIGKILL those still alive after ``grace_s``; reap all."""
    for p in procs:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
