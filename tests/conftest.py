import os

import numpy as np
import pytest

SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared")


@pytest.fixture
def rng():
    return np.random.default_rng(20001)


@pytest.fixture(scope="session")
def mitsuba_variant():
    """The Mitsuba LLVM variant, or a skip that says why it cannot run here."""
    try:
        import mitsuba  # noqa: F401
        from scenes.mitsuba_optics import RenderBackendError, use_variant
    except ImportError as e:
        pytest.skip(f"Mitsuba not installed: {e}")
    try:
        return use_variant()
    except RenderBackendError as e:
        pytest.skip(str(e))


def ideal_bench(**changes):
    """The default bench with ideal optics: thin lens, no filter, flat mirrors."""
    from virtual_bench.bench import default_bench
    ideal = {"camera__lens__kind": "thin", "camera__filter__present": False,
             "camera__mirror1__sag_cylindrical_waves": 0.0}
    return default_bench().with_values(**{**ideal, **changes})


import sys  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "data"))
