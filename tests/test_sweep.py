"""bcam-lab sweep: the spec's parsing and expansion, bad input, resume, the table, and (slow)
real sweeps of cheap renders: re-analysis, bias, the cylinder's D and F, Dask."""
import json
import os

import numpy as np
import pandas as pd
import pytest

from virtual_bench.core import constants as nine
from virtual_bench.core.bench import default_bench
from virtual_bench.lab.cli import main
from virtual_bench.lab.studies import sweep as sweep_mod
from virtual_bench.lab.studies.spec import (SweepError, SweepSpec, parse_analyses,
                                            parse_seeds, parse_set)

CYL = "camera.mirror1.sag_cylindrical_waves"


def spec(sets, mode="grid", seeds=(1,), **kw):
    return SweepSpec(default_bench().to_dict(), [(p, list(v)) for p, v in sets], mode,
                     list(seeds), **kw)


def test_grid_is_every_combination_first_field_slowest_and_zip_pairs_them():
    g = spec([(CYL, [0, 1]), ("camera.mirror2.sag_spherical_waves", [0.0, 0.5, 1.0])])
    pts = g.points()
    assert len(pts) == 6
    assert [p[CYL] for p in pts] == [0, 0, 0, 1, 1, 1]
    assert [p["camera.mirror2.sag_spherical_waves"] for p in pts] == [0.0, 0.5, 1.0] * 2
    z = spec([(CYL, [0, 1, 2]), ("camera.mirror1.cylinder_axis_deg", [0, 45, 90])], "zip")
    assert z.points() == [{CYL: 0, "camera.mirror1.cylinder_axis_deg": 0},
                          {CYL: 1, "camera.mirror1.cylinder_axis_deg": 45},
                          {CYL: 2, "camera.mirror1.cylinder_axis_deg": 90}]
    with pytest.raises(SweepError, match="--zip"):
        spec([(CYL, [0, 1, 2]), ("camera.mirror1.cylinder_axis_deg", [0, 45])], "zip").check()
    assert spec([]).points() == [{}]
    # the point's bench holds the value, validated
    assert g.bench_of(pts[4])["camera.mirror2"]["sag_spherical_waves"] == 0.5


def test_seeds_ranges_and_lists():
    assert parse_seeds("1-4,9") == [1, 2, 3, 4, 9]
    assert parse_seeds("7") == [7]
    assert parse_seeds("0-2") == [0, 1, 2]
    for bad in ("4-1", "a", "1,1", "", "1-", "-3", "1.5", "1-3,2"):
        with pytest.raises(SweepError, match="--seeds"):
            parse_seeds(bad)


def test_set_values_are_typed_as_the_field():
    assert parse_set(f"{CYL}=0,1,2.5") == (CYL, [0, 1, 2.5])
    assert parse_set("camera.mirror1.tilt_mrad=[0,0],[0.5,1]") == (
        "camera.mirror1.tilt_mrad", [[0, 0], [0.5, 1]])
    assert parse_set("camera.mirror1.zernike_waves={Z6 = 0.5},{}")[1] == [{"Z6": 0.5}, {}]
    assert parse_set("camera.sensor=TC255P,ICX424")[1] == ["TC255P", "ICX424"]
    assert parse_set("errors.cmm.on=true,false")[1] == [True, False]
    with pytest.raises(SweepError, match="unknown field.*sag_spherical_waves"):
        parse_set("camera.mirror1.sag_cylinder=1")
    with pytest.raises(SweepError, match="unknown field"):
        parse_set("nonsense.thing=1")
    with pytest.raises(SweepError, match="not a number"):
        parse_set(f"{CYL}=1,two")
    with pytest.raises(SweepError, match="FIELD=V1"):
        parse_set(CYL)
    # a value of the wrong type for the field is named when the bench is built
    with pytest.raises(SweepError, match="camera.mirror1.grid.*expected an integer"):
        spec([parse_set("camera.mirror1.grid=101,2.5")]).check()
    # a term's size swept while the term is switched on at some points is a study
    spec([parse_set("errors.cmm.on=true,false"),
          parse_set("errors.cmm.accuracy_mm=0.001,0.01")]).check()
    assert parse_analyses("model,field") == ["model", "field"]
    with pytest.raises(SweepError, match="--analyses"):
        parse_analyses("field,pixels")


@pytest.mark.parametrize("args, flag", [
    (["--set", "camera.mirror1.sag_cylinder=0,1"], "--set camera.mirror1.sag_cylinder"),
    (["--set", f"{CYL}=0,x"], f"--set {CYL}"),
    (["--set", "camera.mirror1.grid=1.5"], "--set camera.mirror1.grid"),
    (["--set", f"{CYL}=0,1", "--seeds", "3-1"], "--seeds 3-1"),
    (["--set", f"{CYL}=0,1", "--grid", "--zip"], "--zip"),
    (["--set", f"{CYL}=0,1", "--errors", "all,-nonsense"], "--errors"),
    (["--set", f"{CYL}=0,1", "--errors", "none,spot_noise"], "mirror_figure"),
    (["--set", f"{CYL}=0,1", "--errors="], "--errors '': expected a comma list"),  # as calibrate
    (["--analyses", "field,pixels"], "--analyses"),
    (["--set", "errors.cmm={on = false}"], "e.g. errors."),  # [errors] holds only tables
    (["--set", "errors.cmm.accuracy_mm=" + "[" * 1000 + "]" * 1000], "nested too deeply"),
    (["--set", "errors.cmm.accuracy_mm=0.0076,1180591620717411303424"], "finite number"),
    (["--set", "errors.block_rotation.sigma_mrad=0.1,1e5"], "from 0 to 10"),
    (["--set", "errors.cmm.accuracy_mm=0.001,0.01", "--errors", "all,-cmm"],
     "--set errors.cmm.accuracy_mm: a size of the error term cmm, which is off"),
    (["--set", f"{CYL}=0,1", "--seeds", "\uff11"], "--seeds"),  # a full-width digit
    (["--jobs", "0"], "--jobs"),
    (["--jobs", "2", "--scheduler", "tcp://x:1"], "--scheduler"),
])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, args, flag):
    out = tmp_path / "sweep"
    assert main(["sweep", "--out", str(out), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("bcam-lab: error:") and flag in err, err
    assert not out.exists()


def test_an_out_folder_holding_something_else_is_refused_untouched(tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert main(["sweep", "--out", str(out), "--set", f"{CYL}=0,1"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and "something else" in err
    assert sorted(os.listdir(out)) == ["notes.txt"]
    f = tmp_path / "afile"
    f.write_text("x")
    assert main(["sweep", "--out", str(f)]) == 2
    assert "a file" in capsys.readouterr().err


def fake_task(calls):
    """A run_task stand-in without rendering: rows from the point, seed and analysis."""
    def task(spec_json, i, seed, sessions_dir, analyses):
        calls.append((i, seed, tuple(analyses)))
        s = SweepSpec.from_json(spec_json)
        point = s.points()[i]
        folder = os.path.join(sessions_dir, f"p{i:03d}_s{seed}")
        os.makedirs(folder, exist_ok=True)
        with open(os.path.join(folder, "session.json"), "w") as f:
            f.write("{}")
        rows = {}
        for a in analyses:
            r = {"point": i, **point, "seed": seed, "analysis": a, "method": "joint"}
            for k, c in enumerate(nine.NAMES):
                b = 0.1 * k * point.get(CYL, 0) + 0.01 * seed + (a == "light") * 0.5
                r.update({c: 1.0 + b, f"sigma_{c}": 0.2, f"truth_{c}": 1.0, f"bias_{c}": b,
                          f"z_{c}": b / 0.2, f"pairs_{c}": 0.05 * (k + 1) * seed})
            r.update({"rms_residual_um": 0.1, "n_rejected": 0, "model_error_rms_um": 0.0})
            rows[a] = [r]
        return {"rows": rows, "timings_s": {"calibrate_s": 0.0, "render_s": 0.0,
                                            "run_analysis_s": 0.0, "reanalysis_s": 0.0}}
    return task


class Interrupt(Exception):
    pass


@pytest.mark.slow  # 11 s: a sweep run, killed and resumed
def test_an_interrupted_sweep_resumes_repeating_nothing_and_gives_the_same_table(
        tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(sweep_mod, "run_task", fake_task(calls))
    s = spec([(CYL, [0, 1, 2])], seeds=[1, 2], analyses=["field", "light"])
    whole = sweep_mod.run_sweep(s, str(tmp_path / "whole"), progress=False)
    assert len(calls) == 6
    calls.clear()

    def stop_after_two(name, seen=[]):
        seen.append(name)
        if len(seen) == 2:
            raise Interrupt
    out = tmp_path / "cut"
    with pytest.raises(Interrupt):
        sweep_mod.run_sweep(s, str(out), progress=False, on_done=stop_after_two)
    first = {p: os.stat(out / "rows" / p).st_mtime_ns for p in os.listdir(out / "rows")}
    assert len(first) == 4 and len(calls) == 2
    calls.clear()
    again = sweep_mod.run_sweep(s, str(out), progress=False)
    assert len(calls) == 4 and not {(0, 1), (0, 2)} & {c[:2] for c in calls}
    assert all(os.stat(out / "rows" / p).st_mtime_ns == t for p, t in first.items())
    for name in ("results.parquet", "results.csv", "summary.csv"):
        assert (out / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name
    pd.testing.assert_frame_equal(again["frame"], whole["frame"])
    # finished: run again, nothing to do; a new analysis alone is the only work
    calls.clear()
    sweep_mod.run_sweep(s, str(out), progress=False)
    assert calls == []
    sweep_mod.run_sweep(spec([(CYL, [0, 1, 2])], seeds=[1, 2], analyses=["field", "model"]),
                        str(out), progress=False)
    assert sorted(calls) == [(i, k, ("model",)) for i in range(3) for k in (1, 2)]
    # another sweep's settings in the same folder are refused
    with pytest.raises(SweepError, match="holds another sweep.*seeds"):
        sweep_mod.prepare(spec([(CYL, [0, 1, 2])], seeds=[1, 2, 3]), str(out))


def test_the_table_and_summary_have_their_columns_and_statistics(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep_mod, "run_task", fake_task([]))
    s = spec([(CYL, [0, 2])], seeds=[1, 2, 3], analyses=["field", "light"])
    r = sweep_mod.run_sweep(s, str(tmp_path / "t"), progress=False)
    f = pd.read_parquet(tmp_path / "t" / "results.parquet")
    assert list(f.columns[:6]) == ["point", CYL, "seed", "analysis", "method", "Px"]
    assert len(f) == 2 * 3 * 2
    assert list(f["seed"][:4]) == [1, 1, 2, 2] and list(f["analysis"][:2]) == ["field", "light"]
    csv = pd.read_csv(tmp_path / "t" / "results.csv")
    assert np.allclose(csv["bias_F"], f["bias_F"])
    summ = r["summary"]
    row = summ[(summ.point == 1) & (summ.analysis == "light") & (summ.constant == "F")].iloc[0]
    b = np.array([0.1 * 5 * 2 + 0.01 * k + 0.5 for k in (1, 2, 3)])
    assert row.n_seeds == 3 and np.isclose(row.mean_bias, b.mean())
    assert np.isclose(row.std_over_seeds, b.std(ddof=1))
    assert np.isclose(row.sem_bias, b.std(ddof=1) / np.sqrt(3))
    assert np.isclose(row.mean_sigma, 0.2)
    p = np.array([0.05 * 6 * k for k in (1, 2, 3)])  # F is the sixth constant
    assert np.isclose(row.rms_pairs, np.sqrt(np.mean(p ** 2)))
    assert np.allclose(f["pairs_F"][f["seed"] == 2], 0.6)
    for name in ("bias_joint.png", "sweep.html", "summary.csv"):
        assert (tmp_path / "t" / name).stat().st_size > 1000, name


def test_plot_draws_a_finished_sweep_again_and_refuses_other_folders(tmp_path, monkeypatch,
                                                                      capsys):
    monkeypatch.setattr(sweep_mod, "run_task", fake_task([]))
    out = tmp_path / "t"
    sweep_mod.run_sweep(spec([(CYL, [0, 2])], seeds=[1, 2]), str(out), progress=False)
    before = (out / "summary.csv").read_bytes()
    for name in ("summary.csv", "sweep.html", "bias_joint.png"):
        (out / name).unlink()
    assert main(["plot", str(out)]) == 0
    assert (out / "summary.csv").read_bytes() == before and (out / "sweep.html").is_file()
    capsys.readouterr()
    assert main(["plot", str(tmp_path)]) == 2  # no manifest
    assert "not a sweep's manifest" in capsys.readouterr().err
    (out / "rows" / os.listdir(out / "rows")[0]).unlink()
    assert main(["plot", str(out)]) == 2
    assert "not finished" in capsys.readouterr().err
    assert main(["reanalyse", str(tmp_path / "none")]) == 2
    assert "not a finished calibration session" in capsys.readouterr().err


# ---- real sweeps of cheap renders (numpy tracer, uniform source, 1 ray per pixel, no
# diffraction, no Freiburg): the spot noise and the figure on, every other error off ----

CHEAP = dict(errors="none,spot_noise,mirror_figure", spp=1, tracer="reference",
             source="uniform", diffraction=False, freiburg=False)


@pytest.fixture(scope="module")
def real(tmp_path_factory):
    """0 and 2 waves of mirror 1's cylinder, seed 1, interrupted after the first point and
    resumed; with the first point's image mtimes before the resume."""
    out = tmp_path_factory.mktemp("real") / "sweep"
    s = spec([(CYL, [0.0, 2.0])], **CHEAP)

    def stop(name):
        raise Interrupt
    with pytest.raises(Interrupt):
        sweep_mod.run_sweep(s, str(out), progress=False, on_done=stop)
    images = out / "sessions" / "p000_s1" / "images"
    mtimes = {p: os.stat(images / p).st_mtime_ns for p in os.listdir(images)}
    result = sweep_mod.run_sweep(s, str(out), progress=False)
    return out, result, mtimes


@pytest.mark.slow
def test_reanalysis_is_the_direct_analysis_and_bias_is_fit_minus_truth(real):
    from virtual_bench.lab.results import load_run
    from virtual_bench.lab.studies.reanalysis import reanalyse
    out, result, _ = real
    f = result["frame"]
    for p in (0, 1):
        folder = out / "sessions" / f"p00{p}_s1"
        run = load_run(str(folder))
        again = reanalyse(str(folder), "field")
        for m, fit in run.calibration.fits.items():
            assert np.array_equal(again.fits[m].constants(), fit.constants()), m
            assert np.array_equal(again.fits[m].sigma, fit.sigma), m
        js = json.loads((folder / "constants.json").read_text())
        truth = js["truth"]["camera"]
        for m, e in js["methods"].items():
            row = f[(f.point == p) & (f.analysis == "field") & (f.method == m)].iloc[0]
            assert row.F == e["ccd_to_pivot_mm"] and row.sigma_F == e["sigma"]["ccd_to_pivot_mm"]
            assert np.isclose(row.bias_F, e["ccd_to_pivot_mm"] - truth["ccd_to_pivot_mm"],
                              rtol=0, atol=1e-12)
            assert np.isclose(row.bias_Py, e["pivot_mm"][1] - truth["pivot_mm"][1], atol=1e-12)
            # D and -D are the same distortion (SPEC 2.3): the truth's sign nearer the fit's
            d_fit, d_true = np.array(e["distortion"]), np.array(truth["distortion"])
            d_true = -d_true if d_fit @ d_true < 0 else d_true
            assert np.isclose(row.bias_Dx, d_fit[0] - d_true[0], atol=1e-12)
            assert np.isclose(row.z_F, row.bias_F / row.sigma_F)
    assert set(f.analysis) == {"field", "light", "model"} and len(f) == 2 * 3 * 4


@pytest.mark.slow
def test_resumed_sweep_took_no_image_again(real):
    out, _, mtimes = real
    images = out / "sessions" / "p000_s1" / "images"
    assert all(os.stat(images / p).st_mtime_ns == t for p, t in mtimes.items())
    assert sorted(os.listdir(images)) == sorted(mtimes)


@pytest.mark.slow
def test_cylinder_d_and_f_per_wave_and_symmetric_spots(real):
    """Mirror 1's cylinder (axis u): per wave |D| 5.53e-3 along image x and F -0.846 mm
    (the first-order theory, README's table), in the truth and in the joint fit of the
    light centroids; the model analysis's noise-free spots give the truth back; the field
    minus light centroids of the flat mirror's symmetric spots are zero within noise."""
    _, result, _ = real
    f = result["frame"]

    def one(p, a, m="joint"):
        return f[(f.point == p) & (f.analysis == a) & (f.method == m)].iloc[0]
    for col in ("truth_F", "F"):
        dF = (one(1, "light")[col] - one(0, "light")[col]) / 2
        assert abs(dF - -0.846) < 0.05 * 0.846, (col, dF)
    for col in ("truth_Dx", "Dx"):
        dD = (one(1, "light")[col] - one(0, "light")[col]) / 2
        assert abs(dD - 5.53e-3) < 0.05 * 5.53e-3, (col, dD)
    for p in (0, 1):
        m = one(p, "model")
        assert all(abs(m[f"bias_{c}"]) < 1e-6 for c in nine.NAMES), m
    flat = one(0, "field")
    n = flat.field_minus_light_n
    assert n == 32
    for ax in ("x", "y"):
        sem = flat[f"field_minus_light_std_{ax}_um"] / np.sqrt(n)
        assert abs(flat[f"field_minus_light_mean_{ax}_um"]) < 4 * sem, flat


@pytest.mark.slow
def test_the_cli_on_a_local_dask_cluster_gives_the_same_table(real, tmp_path, capsys):
    out, _, _ = real
    other = tmp_path / "dask"
    assert main(["sweep", "--out", str(other), "--set", f"{CYL}=0.0,2.0", "--errors",
                 CHEAP["errors"], "--spp", "1", "--tracer", "reference", "--source", "uniform",
                 "--no-diffraction", "--no-freiburg", "--jobs", "1"]) == 0
    said = capsys.readouterr()
    assert "2 tasks" in said.out and "results.parquet" in said.out
    assert "sweep: 2/2" in said.err  # plain progress lines off a terminal
    for name in ("results.parquet", "results.csv", "summary.csv"):
        assert (other / name).read_bytes() == (out / name).read_bytes(), name


@pytest.mark.slow
def test_reanalyse_command_gives_the_tables_bias(real, capsys):
    out, result, _ = real
    f = result["frame"]
    assert main(["reanalyse", str(out / "sessions" / "p001_s1"), "--analyses", "light",
                 "--json"]) == 0
    js = json.loads(capsys.readouterr().out)
    row = f[(f.point == 1) & (f.analysis == "light") & (f.method == "joint")].iloc[0]
    assert np.isclose(js["light"]["joint"]["bias"]["ccd_to_pivot_mm"], row.bias_F, atol=1e-12)
