"""A service started by `telesocial up` dies with it, however the launcher dies.

Two mechanisms, because a killed launcher (SIGKILL, an OOM kill, a closed SSH
session) runs no cleanup code of its own:

- Linux: the child asks the kernel for SIGTERM when its parent goes
  (`prctl(PR_SET_PDEATHSIG)`, set between fork and exec). The kernel sends it
  when the *thread* that forked the child exits, which in the launcher is the
  one that runs the supervisor for the whole life of the stack.
- Anywhere: the launcher holds the write end of a pipe whose read end every
  child inherits (`TELESOCIAL_LAUNCHER_FD`); the kernel closes the write end
  when the launcher dies however it dies, the read returns end-of-file, and
  the child's Node stops as on SIGTERM; a child still there `GRACE_S` (1 s)
  later exits hard (`os._exit`), whatever its stop was waiting on (a service
  must be gone within 2 s of its launcher). Only a direct child of the launcher
  (`TELESOCIAL_LAUNCHER_PID`) watches: a grandchild that inherited the
  variables but not the descriptor must not read some other file.

Under `docker compose` neither is needed: the container runtime stops a
service's container, and everything in it, with its project.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import stat
import sys
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

FD_ENV = "TELESOCIAL_LAUNCHER_FD"
#: Seconds a child may take to stop once its launcher is gone, before it exits hard.
GRACE_S = 1.0
PID_ENV = "TELESOCIAL_LAUNCHER_PID"
_PR_SET_PDEATHSIG = 1

try:  # loaded in the parent: the child between fork and exec only calls it
    _LIBC: ctypes.CDLL | None = (
        ctypes.CDLL(None, use_errno=True) if sys.platform == "linux" else None
    )
except OSError:
    _LIBC = None


def die_with_parent(parent: int) -> Callable[[], None]:
    """A `preexec_fn` that makes the child get SIGTERM when `parent` (the launcher) dies."""

    def preexec() -> None:
        if _LIBC is not None:
            _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before prctl: nobody will signal us
            os.kill(os.getpid(), signal.SIGTERM)

    return preexec


def child_environment(read_fd: int) -> dict[str, str]:
    """What a child needs to know to watch the pipe (added to its environment)."""
    return {FD_ENV: str(read_fd), PID_ENV: str(os.getpid())}


def watch_launcher(on_gone: Callable[[], object]) -> threading.Thread | None:
    """Call `on_gone()` when the launcher that started this process is gone; None if it
    was not started by one (or this is not its direct child)."""
    fd_text, pid_text = os.environ.get(FD_ENV), os.environ.get(PID_ENV)
    if not (fd_text and pid_text and fd_text.isdigit() and pid_text.isdigit()):
        return None
    if os.getppid() != int(pid_text):
        return None  # a grandchild: the descriptor, if any, is not the launcher's pipe
    fd = int(fd_text)
    try:
        if not stat.S_ISFIFO(os.fstat(fd).st_mode):
            return None
    except OSError:
        return None

    def wait() -> None:
        try:
            while os.read(fd, 4096):  # the launcher never writes: only EOF comes
                pass
        except OSError:
            pass
        log.warning("the launcher (pid %s) is gone: stopping", pid_text)
        on_gone()
        # A clean stop takes tens of milliseconds; one that hangs (a zenoh call waiting on
        # the router that died with the launcher) must not outlive the launcher long.
        time.sleep(GRACE_S)
        log.error("still running %.1f s after the launcher went: exiting now", GRACE_S)
        os._exit(1)

    thread = threading.Thread(target=wait, name="launcher-watch", daemon=True)
    thread.start()
    return thread
