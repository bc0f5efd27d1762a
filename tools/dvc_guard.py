"""One ``dvc`` command that stops cleanly when told to, or when its parent dies.

Usage: python tools/dvc_guard.py DVC_ARGS...   (runs ``dvc DVC_ARGS...`` in-process)

``tools/repro_parallel.py`` starts every stage as ``python tools/dvc_guard.py
--wait-for-lock repro --single-item <stage>``, in a process group of its own. On
SIGTERM (sent by the runner, or by the kernel when the runner dies, SIGKILL included:
``PR_SET_PDEATHSIG``) the guard terminates the stage's command, that is every process
below this one (SIGTERM, then SIGKILL after ``GRACE_S``), and lets DVC itself finish.
DVC then fails the stage and writes no ``dvc.lock`` entry for it; if the command had
already ended, DVC completes the commit of its outputs and ``dvc.lock``. Killing DVC
itself could leave ``dvc.lock`` cut short, since DVC rewrites that file in place
(``dvc/utils/serialize/_common.py``, ``_dump_data``), and would leave the stage's
command running as an orphan.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
import time

PARENT_ENV = "REPRO_PARALLEL_PARENT"  # the runner's pid, set by tools/repro_parallel.py
GRACE_S = 10.0  # SIGTERM to SIGKILL, for the stage's processes
_PR_SET_PDEATHSIG = 1
_stopping = threading.Event()


def _terminate_descendants() -> None:
    """SIGTERM every process below this one once, SIGKILL what is left after GRACE_S.

    Runs until this process exits, so a command DVC starts after the signal (it was
    waiting for the repository lock) is stopped as soon as it appears.
    """
    import psutil

    me = psutil.Process()
    signalled: set[int] = set()
    deadline = time.monotonic() + GRACE_S
    while True:
        late = time.monotonic() > deadline
        for proc in me.children(recursive=True):
            if proc.pid in signalled and not late:
                continue
            try:
                proc.send_signal(signal.SIGKILL if late else signal.SIGTERM)
            except psutil.Error:
                pass
            signalled.add(proc.pid)
        time.sleep(0.1)


def _on_sigterm(signum: int, frame: object) -> None:
    if not _stopping.is_set():
        _stopping.set()
        threading.Thread(target=_terminate_descendants, daemon=True).start()


def _die_with_parent() -> None:
    """Ask the kernel for SIGTERM when the parent dies (Linux; elsewhere a no-op)."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    expected = os.environ.get(PARENT_ENV)
    if expected and os.getppid() != int(expected):
        # the parent died before prctl took effect
        raise SystemExit("dvc_guard: the runner is gone; not starting")


def main(argv: list[str]) -> int:
    if sys.path and os.path.abspath(sys.path[0]) == os.path.dirname(
        os.path.abspath(__file__)
    ):
        sys.path.pop(0)  # run as a script: tools/ itself is no import root
    signal.signal(signal.SIGTERM, _on_sigterm)
    _die_with_parent()
    from dvc.cli import main as dvc_main

    return dvc_main(argv)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
