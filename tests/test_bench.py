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


def test_flat_mirrors_switch_off_every_figure_field():
    from virtual_bench.core.bench import FIGURE_FIELDS, SCHEMA
    for table in ("camera.mirror1", "camera.mirror2"):
        figure = {k for k in SCHEMA[table] if "waves" in k}
        assert figure <= set(FIGURE_FIELDS[table]), f"{table}: a figure field not in FIGURE_FIELDS"
    b = default_bench().with_values(camera__mirror2__sag_spherical_waves=2.0)
    assert not b.has_flat_mirrors()
    flat = b.with_flat_mirrors()
    assert flat.has_flat_mirrors()
    assert all(flat[t][k] == 0.0 for t in FIGURE_FIELDS for k in FIGURE_FIELDS[t])
    ideal = b.with_ideal_optics()
    assert ideal["camera.lens"]["kind"] == "thin" and not ideal["camera.filter"]["present"]
