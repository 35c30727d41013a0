"""Child processes that end with their parent: a killed ``dmc sweep`` or ``dmc run`` leaves no worker
behind training (or writing) the run its rerun starts again."""

from __future__ import annotations

import signal
import sys


def end_with_parent() -> None:
    """Linux: SIGTERM this process when its parent dies (prctl PR_SET_PDEATHSIG); elsewhere nothing."""
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
