"""The field's calibration database format: round trips and every kind of malformed input."""
import numpy as np
import pytest

from virtual_bench.core.apparatus import Measurements
from virtual_bench.core.database import (CalibrationFileError, calibration_text, load_calibration,
                                          parse_database, read_database, select_calibration)
from virtual_bench.core.note_bench import note_apparatus


def _file(tmp_path, text, name="cal.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_round_trip(tmp_path, rng):
    app = note_apparatus()
    meas = Measurements(rng.normal(1500, 500, (2, 4, 4, 2)))
    p = _file(tmp_path, calibration_text(app, meas, device_id="B44"))
    app2, meas2, ae, de = load_calibration(p)
    assert np.allclose(app2.to_numbers(), app.to_numbers(), atol=1e-6)
    assert np.allclose(meas2.spots_um, meas.spots_um, atol=1e-4)
    assert de.fields["device_id"] == "B44" and ae.title == "apparatus_measurement"


def test_comments_and_several_entries(tmp_path, rng):
    app = note_apparatus()
    m1, m2 = (Measurements(rng.normal(1500, 500, (2, 4, 4, 2))) for _ in range(2))
    text = ("{ a header comment\n spanning lines {nested} }\n"
            + calibration_text(app, m1, device_id="A1") + "\n"
            + calibration_text(app, m2, device_id="A2").replace("data:", "data: {inline}"))
    p = _file(tmp_path, text)
    _, got, _, _ = load_calibration(p, device_id="A2")
    assert np.allclose(got.spots_um, m2.spots_um, atol=1e-4)
    with pytest.raises(CalibrationFileError, match="several device calibrations"):
        load_calibration(p)
    with pytest.raises(CalibrationFileError, match="no entry for device_id 'A3'.*A1, A2"):
        load_calibration(p, device_id="A3")


APP = " ".join(f"{v:.6f}" for v in note_apparatus().to_numbers())
GOOD = """apparatus_measurement:
calibration_type: bcam_camera
apparatus_version: 1
calibration_time: 0
operator_name: me
data:
""" + APP + """
end.
device_calibration:
device_id: X1
calibration_type: bcam_camera
apparatus_version: 1
calibration_time: 0
operator_name: me
data:
""" + " ".join(["100"] * 64) + """
end.
"""


@pytest.mark.parametrize("bad,needle", [
    (GOOD.replace(" ".join(["100"] * 64), " ".join(["100"] * 63)), r"entry 2 .*'X1'.*63 numbers, expected 64"),
    (GOOD.replace("100 100 100 100 100", "100 100 1x0 100 100", 1), r"entry 2 .*line 16: data number 3 is '1x0', expected a number"),
    (GOOD.replace("operator_name: me\ndata:\n1", "data:\n1", 1), r"entry 2 .*line 14: expected field 'operator_name', got 'data:'"),
    (GOOD.replace("calibration_type: bcam_camera\napparatus_version: 1\ncalibration_time: 0\noperator_name: me\ndata:\n100",
                  "calibration_type: bcam_camera\ncalibration_time: 0\napparatus_version: 1\noperator_name: me\ndata:\n100"),
     r"entry 2 .*expected field 'apparatus_version'"),
    (GOOD[: GOOD.rindex("end.")], r"no 'end.'"),
    (GOOD.replace("device_calibration:", "device_calibraton:"), r"line 9: expected an entry title"),
    (GOOD.replace("operator_name: me", "operator_name: {me", 1), r"line 5: comment '\{' is never closed"),
    (GOOD + "}\n", r"'\}' without an opening"),
    (GOOD.replace("apparatus_version: 1", "apparatus_version: 2", 1), r"no apparatus_measurement with calibration_type 'bcam_camera' and apparatus_version '1'"),
])
def test_malformed(tmp_path, bad, needle):
    p = _file(tmp_path, bad)
    with pytest.raises(CalibrationFileError, match=needle) as e:
        load_calibration(p)
    assert str(p) in str(e.value)


def test_coincident_balls_named(tmp_path):
    p = _file(tmp_path, GOOD.replace(APP, " ".join(["1"] * 36) + APP[APP.index(" 1140.0"):]))
    with pytest.raises(CalibrationFileError,
                       match=r"cal.txt: entry 1 \(apparatus_measurement.*mount 0 deg: the slot ball coincides"):
        load_calibration(p)


def test_missing_and_binary_files(tmp_path):
    with pytest.raises(CalibrationFileError, match="cannot read"):
        read_database(tmp_path / "nope.txt")
    p = tmp_path / "bin.txt"
    p.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(CalibrationFileError, match="not a text file"):
        read_database(p)


def test_entries_keep_fields():
    entries = parse_database(GOOD)
    app, dev = select_calibration(entries)
    assert dev.fields == {"device_id": "X1", "calibration_type": "bcam_camera",
                          "apparatus_version": "1", "calibration_time": "0", "operator_name": "me"}
    assert app.data.size == 48 and dev.data.size == 64
