import numpy as np
import pytest

import hinf_opt as ho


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
