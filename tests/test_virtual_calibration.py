"""The virtual calibration end to end (small: low rays per pixel), resume, bad sessions."""
import json
import os

import numpy as np
import pytest

from conftest import ideal_bench
from virtual_bench.lab.acquire import acquire
from virtual_bench.lab.measure import measure
from virtual_bench.lab.plan import acquisition_plan
from virtual_bench.lab.session import Session, SessionError
from virtual_bench.lab.calibration import run_calibration

SPP = 4


def constants(js):
    return np.array([*js["pivot_mm"], *js["axis_mrad"], js["ccd_to_pivot_mm"],
                     js["ccd_rotation_mrad"], *js["distortion"]])


@pytest.mark.slow
def test_spot_noise_only_recovers_the_exact_constants_within_their_sigma(tmp_path,
                                                                         mitsuba_variant):
    r = run_calibration(ideal_bench(), out_dir=str(tmp_path / "s"), seed=5, spp=SPP,
                        errors=ideal_bench().error_model().only("spot_noise"))
    truth = constants(r.truth["camera"])
    for m, js in r.methods_json().items():
        err, sigma = constants(js) - truth, constants(js["sigma"])
        fixed = sigma == 0  # the field fit's D, fixed at 0: the ideal bench's true D is 0
        assert np.all(np.abs(err[~fixed] / sigma[~fixed]) < 4), (m, err / sigma)
        # the truth's D is fitted to the traced map (scenes.truth): zero to its rounding
        assert np.all(np.abs(err[fixed]) < 1e-9) and (m == "field") == fixed.any(), m
    for name, t in r.freiburg.items():
        p, e = t.predicted["joint"], t.methods["joint"]
        assert e.sagitta_rms_urad < 3 * p.sagitta_rms_urad, (name, e, p)
        assert e.absolute_rms_urad < 3 * p.absolute_rms_urad, (name, e, p)
        assert e.n_sagittas >= 8
    assert 0 < r.calibration.rotation_bias_sigma_mrad < 0.5  # the granite bar measured something


class Interrupt(Exception):
    pass


@pytest.mark.slow
def test_resume_loses_nothing_and_repeats_nothing(tmp_path, mitsuba_variant):
    out = str(tmp_path / "s")
    bench = ideal_bench()
    seen = []

    def stop_after_ten(shot):
        seen.append(shot.name)
        if len(seen) == 10:
            raise Interrupt
    with pytest.raises(Interrupt):
        run_calibration(bench, out_dir=out, seed=2, spp=SPP, freiburg=False,
                        errors=bench.error_model().only(None), progress=stop_after_ten)
    first = {n: os.stat(os.path.join(out, "images", n + ".json")).st_mtime_ns for n in seen}
    with pytest.raises(SessionError, match="--resume"):
        run_calibration(bench, out_dir=out, seed=2, spp=SPP, freiburg=False,
                        errors=bench.error_model().only(None))
    r = run_calibration(bench, out_dir=out, seed=2, spp=SPP, freiburg=False, resume=True,
                        errors=bench.error_model().only(None))
    # a perfect block calibration is not taken (its truth is known): the run's own plan
    assert len(r.calibration.plan) < len(acquisition_plan())
    assert r.calibration.taken == len(r.calibration.plan) - 10  # the ten are not taken again
    assert all(os.stat(os.path.join(out, "images", n + ".json")).st_mtime_ns == t
               for n, t in first.items())
    with pytest.raises(SessionError, match="another --seed"):
        run_calibration(bench, out_dir=out, seed=3, spp=SPP, resume=True,
                        errors=bench.error_model().only(None))


def test_corrupt_or_missing_image_is_named(tmp_path, mitsuba_variant):
    from hardware.simulated import SimulatedCamera
    s = Session.open(str(tmp_path / "s"), {"seed": 1}, resume=False)
    plan = acquisition_plan()[:3]
    acquire(SimulatedCamera(ideal_bench(), seed=1, spp=1, source="uniform"), s, plan)
    daq = os.path.join(s.images, plan[1].name + ".daq")
    with open(daq, "r+b") as f:
        f.truncate(500)
    with pytest.raises(SessionError, match=plan[1].name + ".daq"):
        measure(s, plan)
    os.remove(daq)
    with pytest.raises(SessionError, match=plan[1].name):
        measure(s, plan)
    with open(os.path.join(s.images, plan[2].name + ".json"), "w") as f:
        f.write("{not json")
    with pytest.raises(SessionError, match="corrupt sidecar"):
        s.load(plan[2].name)


@pytest.mark.slow
def test_calibrate_command_json(tmp_path, capsys, mitsuba_variant):
    from virtual_bench.lab.cli import main
    bench = tmp_path / "ideal.toml"
    bench.write_text('[camera.lens]\nkind = "thin"\n[camera.filter]\npresent = false\n'
                     '[camera.mirror1]\nsag_cylindrical_waves = 0.0\n')
    out = tmp_path / "run"
    assert main(["calibrate", "--bench", str(bench), "--out", str(out), "--seed", "4",
                 "--spp", str(SPP), "--quick", "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    assert set(js["methods"]) == {"analytic", "global", "joint", "field"}
    for m in ("analytic", "global", "joint", "field"):
        e = js["methods"][m]
        for key in ("freiburg_4m", "freiburg_16m"):
            assert set(e[key]) == {"sagitta_rms_urad", "absolute_rms_urad"}
            assert 0 < e[key]["sagitta_rms_urad"] < 100
        assert e["truth"]["camera"] is not None and "F" not in e["constants"]
    for f in ("report.md", "constants.json", "calibration.txt", "cameras.txt", "bench.json",
              "session.json", "figures/residuals.png", "figures/constants.png"):
        assert (out / f).is_file(), f
    # the report is drawn from the folder alone: `bcam-lab report` redraws the same one
    first = (out / "report.md").read_bytes()
    (out / "report.md").unlink()
    for f in (out / "figures").iterdir():
        f.unlink()
    assert main(["report", str(out)]) == 0
    capsys.readouterr()
    assert (out / "report.md").read_bytes() == first
    assert {f.name for f in (out / "figures").iterdir()} >= {
        "residuals.png", "constants.png", "spot_image.png", "bearing_errors.png",
        "bearing_uncertainty.png"}
    assert "data:image/png;base64," in (out / "report.html").read_text()
    # damaged result files: one line naming the file, never a bug's exit
    def fit(field, value):
        return lambda d: d["fits"]["joint"].update({field: value})
    for name, damage, needle in (
            ("job.json", lambda d: d.update(timings_s=[1, 2]), "malformed: TypeError: timings_s"),
            ("job.json", lambda d: d.update(repeatability={"joint": [1, 2]}),
             "malformed: ValueError: repeatability.joint is [1, 2], expected a list of 9 "
             "numbers"),
            ("job.json", lambda d: d.update(budget={"total": {"joint": 3}}),
             "malformed: ValueError: budget.seed is None, expected an integer 0 to"),
            ("calibration.json", lambda d: d.update(fits={}), "no method's fit"),
            ("calibration.json", fit("covariance", [[1.0]]),
             "fit joint: not a fit result: covariance has shape (1, 1), expected (9, 9)"),
            ("calibration.json", lambda d: d.update(block_xy_mm=[1.0]),
             "block_xy_mm has shape (1,), expected (4, 2)"),
            ("calibration.json", lambda d: d.pop("device_id"), "malformed: ValueError: "
             "device_id is None, expected printable text"),
            ("calibration.json", lambda d: d["plan"][0].update(stage_mm=[0.0]),
             "plan[0].stage_mm is [0.0], expected a list of 2 numbers"),
            ("calibration.json", lambda d: d["fits"].update(bogus=d["fits"]["joint"]),
             "fits holds 'bogus', expected keys among analytic, global, joint, field"),
            ("calibration.json", fit("observability", {"weakest": "x"}),
             "fits.joint.observability.weakest is 'x', expected a list"),
            ("calibration.json", lambda d: d.update(threshold="ten #"),
             "threshold: threshold 'ten #'"),
            ("job.json", lambda d: d.update(repeatability={"joint": [None] * 9}),
             "repeatability.joint[0] is None, expected a number"),
            ("job.json", lambda d: d.update(camera_id="V\x1b[2J"),
             "camera_id is 'V\\x1b[2J', expected printable text"),
            ("constants.json", lambda d: d.update(truth="x"), "truth is 'x', expected an object"),
            ("constants.json", lambda d: d.pop("seed"), "seed is None, expected an integer 0 to "
             "4294967295")):
        keep = (out / name).read_text()
        d = json.loads(keep)
        damage(d)
        (out / name).write_text(json.dumps(d))
        drawn = {f.name: f.stat().st_mtime_ns for f in (out / "figures").iterdir()}
        assert main(["report", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"{out / name}: " in err and needle in err and len(err.splitlines()) == 1, err
        assert {f.name: f.stat().st_mtime_ns for f in (out / "figures").iterdir()} == drawn
        (out / name).write_text(keep)
    # the session's database file is the field's format: bcam-lab fit reads it
    assert main(["fit", str(out / "calibration.txt"), "--json"]) == 0
    fit = json.loads(capsys.readouterr().out)
    # the command's joint fit has no apparatus priors and knows nothing of the set-up's
    # placements, the session's has both (errors in variables): on the same data the
    # command's is the poorer (the block placed 0.1-0.2 mm off in range moves it ~0.3 mm in
    # F) and says so; the session's is within its sigma of the truth
    joint = js["methods"]["joint"]
    true_f = joint["truth"]["camera"]["ccd_to_pivot_mm"]
    assert abs(joint["constants"]["ccd_to_pivot_mm"] - true_f) \
        < 3 * joint["sigma"]["ccd_to_pivot_mm"]
    assert fit["sigma"]["ccd_to_pivot_mm"] > joint["sigma"]["ccd_to_pivot_mm"]
    assert abs(fit["ccd_to_pivot_mm"] - true_f) < 2 * fit["sigma"]["ccd_to_pivot_mm"]


@pytest.mark.slow
def test_an_icx424_bench_recovers_its_exact_constants_without_a_sensor_code(tmp_path, capsys):
    """`bcam-lab calibrate --bench icx424.toml` (ideal optics, an ICX424 CCD; the numpy
    tracer, so no Mitsuba is needed): every method within 4 of its stated sigma of the
    exact constants, sensor code 2 from the images, no --sensor-code given."""
    from virtual_bench.lab.cli import main
    bench = tmp_path / "icx424.toml"
    bench.write_text('[camera]\nsensor = "ICX424"\n[camera.lens]\nkind = "thin"\n'
                     '[camera.filter]\npresent = false\n'
                     '[camera.mirror1]\nsag_cylindrical_waves = 0.0\n')
    out = tmp_path / "run"
    assert main(["calibrate", "--bench", str(bench), "--out", str(out), "--quick",
                 "--tracer", "reference", "--source", "uniform", "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    for m in ("analytic", "global", "joint"):
        e = js["methods"][m]
        z = (constants(e["constants"]) - constants(e["truth"]["camera"])) / constants(e["sigma"])
        assert np.all(np.abs(z) < 4), (m, z)
    assert js["methods"]["field"]["camera_string"].split()[6] == "2"
    assert "calibration_type: icx424_fc" in (out / "calibration.txt").read_text()
