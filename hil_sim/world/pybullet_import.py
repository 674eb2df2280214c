"""pybullet, imported without its banner: the one place the project imports it.

pybullet's C module prints `pybullet build time: ...` on stderr when it is imported, so
every command that touched the world began with a line a user reads as trouble. The
import runs with file descriptor 2 pointed at /dev/null (the banner comes from C, so
`sys.stderr` alone would not catch it), and stderr is restored right after, also when
the import fails, so the ImportError itself is seen. Everything else imports `pb` from here.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType


def import_quietly() -> ModuleType:
    """Import pybullet with the process's stderr (fd 2) silenced for the import alone."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as devnull:
            os.dup2(devnull.fileno(), 2)
            import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
    return pybullet


pb = import_quietly()
