"""lab/result_checks.py on hand-made result dicts: what a valid session may hold passes
(a bench named "", a singular fit's condition number written as null, a quick job's
null budget), and each damage is named by its field."""
import pytest

from virtual_bench.lab.result_checks import check_budget, check_job


def _job(**changes):
    job = {"seed": 1, "camera_id": "VBCAM1", "bench_name": "note-2000-default",
           "kind": "simulated", "repeatability": None, "budget": None,
           "timings_s": {"total_s": 21.8}, "images_taken": 93}
    return {**job, **changes}


def _cell():
    return {"constants": [0.001] * 9, "freiburg_4m": {"sagitta_rms_urad": 7.1,
                                                      "absolute_rms_urad": 39.6}}


def _budget(**changes):
    b = {"seed": 1, "draws": 16, "pairings": 8, "terms": ["spot_noise", "cmm"],
         "rows": {"spot_noise": {"joint": _cell()}, "cmm": {"joint": _cell()}},
         "total": {"joint": _cell()}, "quadrature": {"joint": _cell()},
         "bias": {"model and method": {"joint": _cell(), "analytic-global": _cell()}}}
    return {**b, **changes}


def test_what_a_valid_session_may_hold_passes():
    check_job(_job())
    check_job(_job(bench_name=""))  # a bench file may name its bench ""
    check_job(_job(images_taken=None, repeatability={"joint": [0.0] * 9}, budget=_budget()))
    check_budget(_budget(pairings=1))


@pytest.mark.parametrize("job,message", [
    (_job(camera_id=""), "camera_id is '', expected printable text of 1 to 1000"),
    (_job(kind="sim\nulated"), "kind is 'sim\\nulated', expected printable text"),
    (_job(seed=-1), "seed is -1, expected an integer 0 to 4294967295"),
    (_job(seed=True), "seed is True, expected an integer"),
    (_job(images_taken=1.5), "images_taken is 1.5, expected an integer 0 to"),
    (_job(timings_s={"total_s": -5}), "timings_s.total_s is -5, expected a number >= 0"),
    (_job(repeatability={"joint": [0.0] * 8}), "repeatability.joint is [0.0, 0.0"),
    (_job(repeatability={"bogus": [0.0] * 9}), "repeatability holds 'bogus', expected keys "
     "among analytic, global, joint, field"),
    (_job(budget=_budget(draws="x")), "budget.draws is 'x', expected an integer 1 to"),
    (_job(budget=_budget(terms=["spot_noise", "bogus"])), "budget.terms is ['spot_noise', "
     "'bogus'], expected a list of the error model's terms"),
    (_job(budget=_budget(rows={"spot_noise": {"joint": _cell()}})),
     "budget.rows.cmm is None, expected an object"),
    (_job(budget=_budget(total={"joint": {"constants": [1.0] * 9,
                                          "freiburg_4m": {"sagitta_rms_urad": "x"}}})),
     "budget.total.joint.freiburg_4m.sagitta_rms_urad is 'x', expected a number"),
])
def test_each_damage_is_named_by_its_field(job, message):
    with pytest.raises(ValueError) as e:
        check_job(job)
    assert message in str(e.value), str(e.value)
