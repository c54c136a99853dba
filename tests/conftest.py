import os

import numpy as np
import pytest

#: The project's shared folder (real BCAM images): $BCAM_LAB_SHARED, else ../shared beside
#: the checkout. Its images are read from there, never copied in.
SHARED = os.environ.get("BCAM_LAB_SHARED") or os.path.join(os.path.dirname(__file__), "..", "..",
                                                           "shared")
SAMPLES = os.path.join(SHARED, "data", "lwdaq-sample-images")


@pytest.fixture
def samples():
    """The folder of the field's real sample images. Absent, a test that needs it is
    skipped on a developer's machine and fails in CI (.ci/run sets BCAM_LAB_CI=1), so that
    CI never passes without having run it."""
    if os.path.isdir(SAMPLES):
        return SAMPLES
    why = f"the real sample images are absent ({os.path.abspath(SAMPLES)})"
    if os.environ.get("BCAM_LAB_CI"):
        pytest.fail(why + ": CI must run this test (give the folder with BCAM_LAB_SHARED)")
    pytest.skip(why)


@pytest.fixture
def no_hang():
    """A read that blocks (a FIFO opened as a regular file: the bug) fails its test in
    30 s instead of hanging the run (SIGALRM: the main thread, Linux)."""
    import signal

    def stop(*_):
        raise TimeoutError("blocked: a FIFO or a device was opened as a regular file")
    old = signal.signal(signal.SIGALRM, stop)
    signal.alarm(30)
    yield
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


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
    """The default bench with ideal optics (thin lens, no filter, flat mirrors), then
    `changes` (Bench.with_values keywords)."""
    from virtual_bench.core.bench import default_bench
    return default_bench().with_ideal_optics().with_values(**changes)


import sys  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "data"))
