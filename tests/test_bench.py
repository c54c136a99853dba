import os

import numpy as np
import pytest

from virtual_bench.core.bench import BenchError, bench_from_toml, default_bench, load_bench


def test_default_bench_is_the_notes_apparatus():
    b = default_bench()
    assert b["camera"]["sensor"] == "TC255P" and b["camera.lens"]["kind"] == "thick"
    app = b.apparatus()
    assert app.balls_global.shape == (4, 3, 3)
    assert np.allclose(app.sources_xy_mm[0], [54.568, 72.920])
    assert np.allclose(app.ranges_z_mm, [1140.0, 2540.0])


def test_fields_left_out_take_the_defaults_and_changes_are_validated():
    b = bench_from_toml('[camera.lens]\nkind = "thin"\n', source="t.toml")
    assert b["camera.lens"]["kind"] == "thin"
    assert b["camera.fold"] == default_bench()["camera.fold"]
    assert b.with_values(camera__stop__offset_mm=[0.1, 0.2])["camera.stop"]["offset_mm"] == [0.1, 0.2]


@pytest.mark.parametrize("text,needle", [
    ("[camera.stop]\nofset_mm = [1, 2]\n", "unknown field 'ofset_mm'"),
    ("[camera.stop]\noffset_mm = [1, 'a']\n", "camera.stop.offset_mm"),
    ("[camera.stop]\ndiameter_mm = -3\n", "expected a positive number"),
    ("[camera.lens]\nkind = \"fisheye\"\n", "expected one of thick, thin"),
    ("[camera]\nsensor = \"KAF\"\n", "camera.sensor"),
    ("[camera.stop]\ndiameter_mm = 12.0\n", "within camera.lens.clear_radius_mm"),
    ("[exposure]\nbits = 12\n", "expected 8 or 16"),
    ("[camera.fold]\nccd_path_mm = 50.0\n", "ccd_path_mm"),
    ("camera = 3\n", "must be a table"),
    ("[camera.lens\n", "not valid TOML"),
])
def test_bad_bench_names_file_and_field(text, needle):
    with pytest.raises(BenchError) as e:
        bench_from_toml(text, source="my-bench.toml")
    assert "my-bench.toml" in str(e.value) and needle in str(e.value)


def test_load_bench_from_file(tmp_path):
    p = tmp_path / "b.toml"
    p.write_text('name = "mine"\n[camera.mirror1]\nsag_cylindrical_waves = -2.0\n')
    b = load_bench(str(p))
    assert b["name"] == "mine" and b["camera.mirror1"]["sag_cylindrical_waves"] == -2.0
    with pytest.raises(BenchError, match="cannot read"):
        load_bench(str(tmp_path / "missing.toml"))
    # refused before it is opened: a FIFO would wait for a writer; '' is no file either
    os.mkfifo(tmp_path / "fifo.toml")
    for path, what in ((tmp_path / "fifo.toml", "not a regular file"), (tmp_path, "not a "
                       "regular file"), ("", "^'': cannot read: no such file")):
        with pytest.raises(BenchError, match=what):
            load_bench(str(path))


def test_flat_mirrors_switch_off_every_figure_field(tmp_path):
    from virtual_bench.core.bench import FIGURE_FIELDS, SCHEMA
    for table in ("camera.mirror1", "camera.mirror2", "camera.filter"):
        figure = {k for k in SCHEMA[table] if "waves" in k or k == "height_map_file"}
        assert figure, table
        assert figure <= set(FIGURE_FIELDS[table]), f"{table}: a figure field not in FIGURE_FIELDS"
    heights = tmp_path / "m.npy"
    np.save(heights, np.zeros((101, 101)))
    b = default_bench().with_values(camera__mirror2__sag_spherical_waves=2.0,
                                    camera__mirror1__zernike_waves={"Z8": 0.3},
                                    camera__mirror2__height_map_file=str(heights),
                                    camera__filter__front_zernike_waves={"Z5": 0.1},
                                    camera__mirror1__tilt_mrad=[0.5, 0.0])
    assert not b.has_flat_mirrors()
    flat = b.with_flat_mirrors()
    assert flat.has_flat_mirrors()
    assert all(flat[t][k] == v for t in FIGURE_FIELDS for k, v in FIGURE_FIELDS[t].items())
    assert flat["camera.mirror1"]["tilt_mrad"] == [0.5, 0.0]  # alignment is not figure
    ideal = b.with_ideal_optics()
    assert ideal["camera.lens"]["kind"] == "thin" and not ideal["camera.filter"]["present"]
    assert ideal["camera.mirror1"]["tilt_mrad"] == [0.0, 0.0]


@pytest.mark.parametrize("field,value,needle", [
    ("zernike_waves", {"Z0": 1.0}, "not a Zernike term"),
    ("zernike_waves", {"Z67": 1.0}, "not a Zernike term"),
    ("zernike_waves", {"coma": 1.0}, "not a Zernike term"),
    ("zernike_waves", {"Z8": "big"}, "expected a number (waves)"),
    ("zernike_waves", [0.1, 0.2], "expected a table of Noll-indexed Zernike terms"),
    ("height_map_file", 3, "expected a file name"),
    ("tilt_mrad", [1.0], "expected an array of shape [2]"),
])
def test_bad_figure_fields_name_the_field(field, value, needle):
    with pytest.raises(BenchError) as e:
        default_bench().with_values(**{f"camera__mirror1__{field}": value})
    assert f"camera.mirror1.{field}" in str(e.value) and needle in str(e.value)


def test_zernike_table_from_toml_is_kept_in_noll_order():
    b = bench_from_toml("[camera.mirror2]\nzernike_waves = {Z11 = 0.1, Z5 = -0.2}\n",
                        source="z.toml")
    assert list(b["camera.mirror2"]["zernike_waves"].items()) == [("Z5", -0.2), ("Z11", 0.1)]


def test_height_map_file_is_read_and_checked_when_the_bench_loads(tmp_path):
    good = tmp_path / "ok.csv"
    good.write_text("# an export, nm\n" + "\n".join(", ".join(["1.5"] * 11) for _ in range(11)))
    toml = tmp_path / "b.toml"
    toml.write_text('[camera.mirror1]\nheight_map_file = "ok.csv"\nheight_map_spacing_mm = 1.0\n')
    b = load_bench(str(toml))  # relative to the bench file's folder
    assert b["camera.mirror1"]["height_map_file"] == str(good)
    cases = [("missing.npy", None, "cannot read"),
             ("small.csv", "1 2 3\n4 5 6\n", "at least 4 x 4"),
             ("nan.csv", "\n".join(["1 2 3 nan"] * 4), "finite number"),
             ("words.csv", "\n".join(["a b c d"] * 4), "not a grid of numbers"),
             ("map.png", "", "expected a .npy, .csv or .txt")]
    for name, text, needle in cases:
        if text is not None:
            (tmp_path / name).write_text(text)
        toml.write_text(f'[camera.mirror1]\nheight_map_file = "{name}"\n')
        with pytest.raises(BenchError) as e:
            load_bench(str(toml))
        msg = str(e.value)
        assert str(toml) in msg and name in msg and "camera.mirror1.height_map_file" in msg
        assert needle in msg, msg
    toml.write_text('[camera.mirror1]\nheight_map_file = "ok.csv"\n')  # 11 x 0.1 mm: too small
    with pytest.raises(BenchError, match="expected at least \\+-5.000"):
        load_bench(str(toml))
