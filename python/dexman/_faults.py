"""Injected faults for the tests of a curation's failure paths: ``DEXMAN_FAULT=DEMO:STAGE[:HOW]``
makes demo ``DEMO`` fail at ``STAGE`` (a stage's name, or ``result`` when its result is
saved) by raising (``raise``, the default), exiting (``exit``), being killed (``kill``) or a
full disk (``enospc``)."""

from __future__ import annotations

import errno
import os
import signal

FAULT_ENV = "DEXMAN_FAULT"


def fault(name: str, stage: str) -> None:
    d, s, how = [*os.environ.get(FAULT_ENV, "").split(":"), "raise", "raise"][:3]
    if d != name or s != stage:
        return
    if how == "exit":
        os._exit(3)
    if how == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    if how == "enospc":
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    raise RuntimeError(f"injected fault in {stage}")
