"""The sensor model, the simulated camera (the adapter interface) and `bcam-lab render`."""
import json
import os

import numpy as np
import pytest

from conftest import ideal_bench
from scenes.sensor_model import expose
from virtual_bench.core.bench import default_bench
from virtual_bench.lab.cli import main
from virtual_bench.core.images import read_image

EXPOSURE = default_bench()["exposure"]


def test_sensor_model_scale_noise_saturation_and_bits():
    e = np.zeros((40, 40))
    e[10:30, 10:30] = 1.0
    counts, info = expose(e, EXPOSURE, rng=np.random.default_rng(1))
    assert counts.dtype == np.uint8 and np.isclose(info["peak_electrons"], 150000)
    lit = counts[12:28, 12:28].astype(float)
    expected = EXPOSURE["dark_counts"] + 150000 / EXPOSURE["gain_electrons_per_count"]
    assert abs(lit.mean() - expected) < 0.5
    # noise: shot (sqrt(N) e) and read noise, in counts, then rounding
    sd = np.hypot(np.sqrt(150000), EXPOSURE["read_noise_electrons"]) / 1000
    assert abs(lit.std() - np.sqrt(sd ** 2 + 1 / 12)) < 0.15
    over, info = expose(e, EXPOSURE, rng=np.random.default_rng(1), scale=1e6)
    assert over.max() == 255 and info["saturated_pixels"] >= 400
    c16, _ = expose(e, dict(EXPOSURE, bits=16, gain_electrons_per_count=10.0),
                    rng=np.random.default_rng(1))
    assert c16.dtype == np.uint16 and c16.max() > 15000
    again, _ = expose(e, EXPOSURE, rng=np.random.default_rng(1))
    assert np.array_equal(again, counts)


def test_simulated_camera_implements_the_adapter(mitsuba_variant):
    from hardware.adapter import CameraAdapter
    from hardware.simulated import SimulatedCamera
    cam = SimulatedCamera(ideal_bench(), seed=4, spp=2, source="uniform")
    assert isinstance(cam, CameraAdapter)
    d = cam.describe()
    assert d["kind"] == "simulated" and d["sensor"] == "TC255P" and d["seed"] == 4
    pose = dict(orientation_deg=180, range_name="far", source_ids=[5, 8])
    a = cam.take_image(shot="first", **pose)
    b = cam.take_image(shot="second", **pose)  # another shot of the same pose: new noise
    assert a.metadata["shot_name"] == "first" and b.metadata["shot_name"] == "second"
    assert a.metadata["seed"] != b.metadata["seed"] and not np.array_equal(a.pixels, b.pixels)
    # the same shot is the same image, in this camera or a new one (a resumed process):
    # its seed comes from the shot, not from how many images were taken before
    again = SimulatedCamera(ideal_bench(), seed=4, spp=2, source="uniform").take_image(
        shot="first", **pose)
    assert np.array_equal(again.pixels, a.pixels)
    assert np.array_equal(cam.take_image(shot="first", **pose).pixels, a.pixels)
    assert [s["source_id"] for s in a.metadata["spots"]] == [5, 8]
    with pytest.raises(ValueError, match="expected one of 0, 90, 180, 270"):
        cam.take_image(shot="x", orientation_deg=45, range_name="far", source_ids=[5])


def test_render_command_writes_images_sidecars_and_truth(tmp_path, capsys, mitsuba_variant):
    bench = tmp_path / "ideal.toml"
    bench.write_text('[camera.lens]\nkind = "thin"\n[camera.filter]\npresent = false\n'
                     '[camera.mirror1]\nsag_cylindrical_waves = 0.0\n')
    out = tmp_path / "r"
    assert main(["render", "--bench", str(bench), "--orientation", "90", "--range", "near",
                 "--sources", "6,7", "--spp", "8", "--seed", "3", "--out", str(out)]) == 0
    names = sorted(os.listdir(out))
    assert names == ["o090_near_s6.daq", "o090_near_s6.json", "o090_near_s6.png",
                     "o090_near_s7.daq", "o090_near_s7.json", "o090_near_s7.png", "truth.json"]
    side = json.load(open(out / "o090_near_s6.json"))
    for key in ("bench", "seed", "n_rays", "variant", "versions", "orientation_deg", "spots"):
        assert key in side
    truth = json.load(open(out / "truth.json"))
    assert truth["ideal_camera"] is not None
    t6 = truth["sources"]["6"]
    assert np.abs(np.subtract(t6["centroid_reference_um"], t6["image_of_ideal_um"])).max() < 0.02
    capsys.readouterr()
    assert main(["spots", str(out / "o090_near_s6.daq"), "--num-spots", "1", "--json"]) == 0
    (spot,), = json.loads(capsys.readouterr().out)
    assert np.hypot(spot["x_um"] - t6["centroid_reference_um"][0],
                    spot["y_um"] - t6["centroid_reference_um"][1]) < 2.0
    png, daq = read_image(out / "o090_near_s6.png"), read_image(out / "o090_near_s6.daq")
    assert png.pixels.shape == (244, 344) and png.pixels.dtype == np.uint16
    # the PNG is the same exposure through a 16-bit ADC of the same range: 257 x the counts
    t, l, b, r = daq.bounds
    ratio = png.pixels[t:b + 1, l:r + 1].astype(float) / 257 - daq.pixels[t:b + 1, l:r + 1]
    assert np.abs(ratio).max() <= 0.5 + 1e-9


def test_render_command_rejects_bad_input(tmp_path, capsys):
    assert main(["render", "--orientation", "90", "--range", "near", "--sources", "5,9",
                 "--out", str(tmp_path / "x")]) == 2
    assert "--sources" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera.stop]\ndiameter_mm = 'wide'\n")
    assert main(["render", "--bench", str(bad), "--orientation", "0", "--range", "far",
                 "--out", str(tmp_path / "y")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "camera.stop.diameter_mm" in err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
