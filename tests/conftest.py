import os

import numpy as np
import pytest
from hypothesis import settings

import hinf_opt as ho

# Property tests draw the same examples on every run (a CI run that passes today passes
# tomorrow) and keep no example database in the working tree; HYPOTHESIS_PROFILE=explore
# draws new examples and remembers failures, for looking for trouble on purpose.
settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


@pytest.fixture(scope="session")
def all_cases():
    return {n: ho.cases.load(n) for n in ho.cases.names()}


def nearest_relative_errors(computed, table):
    """For every thesis eigenvalue (re, im) the relative distance to the nearest computed one."""
    ev = np.asarray(computed)
    ev = ev[ev.imag >= -1e-9]
    out = []
    for re_, im_ in table:
        t = complex(re_, im_)
        out.append(float(np.min(np.abs(ev - t)) / abs(t)))
    return np.array(out)
