import os

# One BLAS thread per process: the eigenvalue problems of the stability tests contend
# badly for the two cores of the CI machine otherwise.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(42)
