import os

# One BLAS thread per process: the eigenvalue problems of the stability tests contend
# badly for the two cores of the CI machine otherwise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(42)


def on_a_terminal(args, env=None, timeout=300):
    """Run ``python -m flexsync.cli ARGS`` with its standard output on a pseudo-terminal
    (as a user's shell); returns ``(exit status, what it showed, stderr)``."""
    pty = pytest.importorskip("pty")
    import select
    import subprocess
    import sys

    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "-m", "flexsync.cli", *map(str, args)],
                            stdout=slave, stderr=subprocess.PIPE, env=env)  # fmt: skip
    os.close(slave)
    chunks = []
    while select.select([master], [], [], timeout)[0]:
        try:
            data = os.read(master, 4096)
        except OSError:
            break
        if not data:
            break
        chunks.append(data)
    proc.wait(timeout=timeout)
    os.close(master)
    return proc.returncode, b"".join(chunks).decode(errors="replace"), proc.stderr.read()
