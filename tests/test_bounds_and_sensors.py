"""The driver's analysis bounds and the camera's sensor through the whole procedure:
simulated images carry the bounds, the stage scan stays inside them, a spot that touches
them is left out of every fit and named, an ICX424 camera is fitted as one."""
import numpy as np
import pytest

from model_camera import ModelCamera
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.bench import default_bench
from virtual_bench.core.database import parse_database
from virtual_bench.core.note_bench import note_apparatus, note_cameras
from virtual_bench.core.spots import find_spots
from solvers.result import MissingSpotsError
from virtual_bench.core.apparatus import Measurements, predict_spots
from virtual_bench.lab.acquire import acquire
from virtual_bench.lab.fit import run_method
from virtual_bench.lab.measure import TOUCHES, for_fits, measure
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.procedure import calibrate_with_camera
from virtual_bench.lab.records import DeviceRecord, database_text
from virtual_bench.lab.session import Session
from virtual_bench.lab.stage_scan import stage_centres_mm

TC255P_BOUNDS = (1, 20, 243, 343)  # SPEC 4: top 1, left 20, bottom 243, right 343


def calibrate(camera, tmp_path, **kw):
    app = note_apparatus()
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    return calibrate_with_camera(camera, s, app, nominal_xy_mm=app.sources_xy_mm,
                                 spec=ApparatusSpec.none(), **kw)


@pytest.mark.slow
def test_a_spot_touching_the_bounds_is_left_out_of_every_fit_and_named(tmp_path):
    truth = note_cameras()[0]
    cal = calibrate(ModelCamera(truth, note_apparatus(), cut=[(90, "far", 7)]), tmp_path,
                    stage_centres_mm={0: -2.5, 90: 0.0})
    assert list(cal.excluded_spots) == ["data_far_o090_s7"]
    assert np.isnan(cal.measurements.spots_um[1, 1, 2]).all()  # far, 90 deg, third source
    assert np.isfinite(cal.raw_measurements().spots_um).all()  # kept as measured
    assert set(cal.fits) == {"global", "joint", "field"}
    assert "missing: far 90 deg source index 2" in cal.refused["analytic"]
    for m in ("global", "joint"):
        err = cal.fits[m].constants() - truth.constants()
        assert np.all(np.abs(err[[0, 1, 3, 4, 6]]) < [0.01, 0.01, 0.02, 0.02, 0.3]), (m, err)
        assert np.isnan(cal.fits[m].residuals_um[1, 1, 2]).all()
    # the database file holds the 64 numbers as measured and names the one left out
    r = DeviceRecord().resolve("TC255P", default_id="M1", default_operator="t")
    text = database_text(cal, r, time_s=1, provenance="test")
    dev = parse_database(text)[1]
    assert np.isfinite(dev.data).all() and "data_far_o090_s7" in text


@pytest.mark.slow
def test_the_default_stage_scan_would_run_off_the_bounds(tmp_path):
    cal = calibrate(ModelCamera(note_cameras()[0], note_apparatus()), tmp_path)
    assert {"stage_o000_i19", "stage_o000_i20"} <= set(cal.excluded_spots)
    assert all(k.startswith("stage_o000") for k in cal.excluded_spots)
    assert set(cal.fits) == {"analytic", "global", "joint", "field"}  # the data are whole


@pytest.mark.slow
def test_an_icx424_camera_is_fitted_as_one(tmp_path):
    """700 x 520 images are an ICX424's (7.4 um): the fits take sensor code 2 from them.
    The same data fitted as a TC255P move the axis by mrad (the issue: 7.39 against 1.77),
    so the check can fail."""
    truth = note_cameras()[0].with_(sensor_code=2)
    cam = ModelCamera(truth, note_apparatus())
    img = cam.take_image(shot="s", orientation_deg=0, range_name="near", source_ids=[5])
    assert img.pixels.shape == (520, 700)
    cal = calibrate(cam, tmp_path)
    for m, f in cal.fits.items():
        assert f.camera.sensor_code == 2, m
        if m != "field":
            assert np.abs(f.camera.axis_mrad - truth.axis_mrad).max() < 0.2, m
    wrong = run_method("joint", cal.apparatus, cal.measurements, sensor_code=1)
    assert np.abs(wrong.camera.axis_mrad - truth.axis_mrad).max() > 1.0


def test_measure_names_a_spot_touching_the_bounds(tmp_path):
    plan = [p for p in acquisition_plan() if p.step == "data"][4:8]  # near, 90 degrees
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    acquire(ModelCamera(note_cameras()[0], note_apparatus(), cut=[(90, "near", 6)]), s, plan)
    spots, excluded = measure(s, plan)
    assert excluded == {"data_near_o090_s6": TOUCHES} and len(spots) == 4
    assert np.isnan(for_fits(spots, excluded)["data_near_o090_s6"]).all()
    assert np.isfinite(for_fits(spots, excluded)["data_near_o090_s5"]).all()


def test_the_fits_leave_out_a_missing_spot_or_refuse_by_name(rng):
    app, truth = note_apparatus(), note_cameras()[2]
    spots = predict_spots(truth, app, offset_xy_mm=(0.2, -0.1)) + rng.normal(0, 0.1, (2, 4, 4, 2))
    spots[0, 3, 1] = np.nan  # near, 270 degrees, second source
    meas = Measurements(spots)
    with pytest.raises(MissingSpotsError, match="missing: near 270 deg source index 1"):
        run_method("analytic", app, meas)
    for m in ("global", "joint", "field"):
        f = run_method(m, app, meas)
        assert np.isnan(f.residuals_um[0, 3, 1]).all() and np.isfinite(f.rms_residual_um)
        if m != "field":
            err = np.abs(f.constants() - truth.constants())
            assert np.all(err[[0, 1, 3, 4, 5, 6]] < [0.01, 0.01, 0.02, 0.02, 0.05, 0.1]), (m, err)


def test_the_stage_scan_stays_inside_the_drivers_bounds():
    """Every stage image of the default bench's plan, rendered (numpy tracer), has its
    spot away from the bounds; about the note's centre (0 mm) the 0-degree scan runs off."""
    from scenes.render import BenchRenderer
    bench = default_bench()
    R = BenchRenderer(bench, tracer="reference", source="uniform")

    def touching(plan):
        out = []
        for shot in (s for s in plan if s.step == "stage"):
            img, _ = R.image(shot.orientation_deg, shot.range_name, [shot.source_id],
                             n_rays=8192, seed=1, shift_global_mm=(*shot.stage_mm, 0.0))
            assert img.bounds == TC255P_BOUNDS
            if find_spots(img, "10 #").spots[0].touches_bounds:
                out.append(shot.name)
        return out
    centres = stage_centres_mm(bench)
    assert touching(acquisition_plan(stage_centres_mm=centres)) == []
    assert touching(acquisition_plan())  # the scan about 0 mm at 0 degrees: off the bounds
    assert centres[90] == 0.0 and centres[0] != 0.0


def test_simulated_images_carry_the_drivers_bounds():
    from scenes.render import BenchRenderer
    R = BenchRenderer(default_bench(), tracer="reference", source="uniform")
    img, _ = R.image(0, "near", [5], n_rays=4096, seed=1)
    assert img.bounds == TC255P_BOUNDS and img.pixels.shape == (244, 344)
    R = BenchRenderer(default_bench().with_values(camera__sensor="ICX424"), tracer="reference",
                      source="uniform")
    img, _ = R.image(0, "near", [5], n_rays=4096, seed=1)
    assert img.bounds == (1, 20, 519, 699) and img.pitch_um == 7.4
