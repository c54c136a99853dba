"""The lab's local Dask workers end a failing task as this process's exception, not as
their own tracebacks and log records on stderr, and they warn as `bcam-lab` does."""
import pytest


def _warns_and_fails() -> None:
    import warnings

    import numpy as np
    np.log(np.zeros(1))  # numpy's RuntimeWarning: silenced, as in the CLI
    warnings.warn("a lab warning", UserWarning)
    raise ValueError("the task's own message")


def test_a_workers_failing_task_is_its_exception_here_and_its_warnings_one_line(capfd):
    from virtual_bench.lab.parallel import dask_client
    with dask_client(workers=1) as client:
        with pytest.raises(ValueError, match="the task's own message"):
            client.submit(_warns_and_fails, pure=False).result()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "Compute Failed" not in err, err
    assert "RuntimeWarning" not in err and "divide by zero" not in err, err
    lines = [line for line in err.splitlines() if "a lab warning" in line]
    assert lines == ["bcam-lab: warning: UserWarning: a lab warning"], err


def _sigint_ignored() -> bool:
    import signal
    return signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_the_workers_leave_ctrl_c_to_the_main_process():
    """A terminal's Ctrl-C reaches every process of its group: the workers ignore it, so
    that the main process ends the command in one line (exit 130) and stops them."""
    from virtual_bench.lab.parallel import dask_client
    with dask_client(workers=1) as client:
        assert list(client.run(_sigint_ignored).values()) == [True]


def test_a_source_out_of_view_is_named():
    """No light on the CCD: OutOfView (a ValueError, the CLI's exit 2), not numpy's
    reduction of an empty array."""
    import numpy as np

    from conftest import ideal_bench
    from scenes.rays import Hole
    from scenes.render import BenchRenderer, OutOfView
    R = BenchRenderer(ideal_bench(), tracer="reference", source="uniform")
    near = R.hole(0, "near", 5)
    away = Hole(near.centre + np.array([400.0, 0.0, 0.0]), near.ex, near.ey, near.n,
                near.radius_mm)
    with pytest.raises(OutOfView, match="misses the CCD"):
        R.spot_of_hole(away, n_rays=4096, seed=1)


def _probes_here() -> tuple:
    """(the variant this worker inherited, whether its use_variant would probe)."""
    import os

    import scenes.mitsuba_optics as mo
    probed = []
    mo.choose_variant = lambda *a: probed.append(a) or (None, ["probed"])
    mo._VARIANT = None
    try:
        return os.environ.get(mo.PROBED_ENV), mo.use_variant(), bool(probed)
    finally:
        mo._VARIANT = None


def test_the_workers_take_the_variant_this_process_probed(mitsuba_variant, monkeypatch):
    """A local cluster's workers start with the variant the main process's probe found
    and set it without a probe of their own (a child Python each, 0.4-0.5 s)."""
    import scenes.mitsuba_optics as mo
    from virtual_bench.lab.parallel import dask_client
    monkeypatch.delenv(mo.PROBED_ENV, raising=False)
    monkeypatch.delenv("BCAM_LAB_VARIANT", raising=False)
    monkeypatch.setattr(mo, "_VARIANT", None)
    monkeypatch.setattr(mo, "choose_variant", lambda *a: (mitsuba_variant, ["probed here"]))
    assert mo.use_variant() == mitsuba_variant
    with dask_client(workers=1) as client:
        answers = list(client.run(_probes_here).values())
    assert answers == [(mitsuba_variant, mitsuba_variant, False)]
