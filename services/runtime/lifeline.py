"""A child never outlives the flightstack process that started it.

A launcher (``flightstack up``, ``flightstack sitl``, the tests' process helper) puts its own pid
in each child's environment (``FLIGHTSTACK_PARENT_PID``, :func:`child_env`); the child, at start
(:func:`hold_to_parent`, from the CLI's entry point and the service runtime), asks the kernel for
SIGTERM when that parent dies (``PR_SET_PDEATHSIG``), so a SIGKILLed launcher still ends in each
service's controlled stop: the controller lands the vehicle, the recorder closes its file. A
parent already gone by then (the child was re-parented) is answered at once. A program that is
not ours (PX4) gets the same through ``setpriv --pdeathsig`` (:func:`tied_argv`).

The kernel sends the signal when the parent *thread* that forked the child exits: start children
from a thread that lives as long as the launcher (its main thread).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import signal

PARENT_ENV = "FLIGHTSTACK_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def child_env(env: dict[str, str]) -> dict[str, str]:
    """``env`` for a child this process starts: it will stop when this process dies."""
    return {**env, PARENT_ENV: str(os.getpid())}


def hold_to_parent(sig: int = signal.SIGTERM) -> bool:
    """When started by a flightstack launcher: ``sig`` to this process when it dies (True: armed)."""
    raw = os.environ.get(PARENT_ENV, "")
    if not raw.isdigit():
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):  # not Linux
        return False
    if os.getppid() != int(raw):  # the launcher died before we asked: act on it now
        os.kill(os.getpid(), sig)
    return True


def tied_argv(argv: list[str], sig: str = "TERM") -> list[str]:
    """``argv`` run so that it gets SIG``sig`` when this process's thread that starts it dies
    (util-linux ``setpriv --pdeathsig``); as it is where setpriv is missing."""
    setpriv = shutil.which("setpriv")
    return [setpriv, f"--pdeathsig={sig}", "--", *argv] if setpriv else list(argv)
