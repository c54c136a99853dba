"""The field's calibration database format (SPEC 4), written out literally: reading the
field's files, writing files the field's reader takes, appending, choosing an entry."""
import re

import numpy as np
import pytest

from virtual_bench.core.apparatus import Measurements
from virtual_bench.core.calibration_types import CAMERA_TYPES, resolve_sensor_code
from virtual_bench.core.database import (CalibrationFileError, append_entries, calibration_text,
                                          load_calibration, parse_database, read_database,
                                          select_calibration)
from virtual_bench.core.note_bench import note_apparatus

APP = " ".join(f"{v:.6f}" for v in note_apparatus().to_numbers())
SPOTS = " ".join(["100"] * 64)
SPOTS2 = " ".join(["200"] * 64)
SPOTS3 = " ".join(["300"] * 64)

# A database file as the field writes it: apparatus entries with measurement_time, several
# device calibrations, comments anywhere (SPEC 4). Times are UNIX seconds.
FIELD_FILE = f"""{{BCAM calibration database of a lab, kept by its calibrator}}
apparatus_measurement:
calibration_type: black_polar_fc
apparatus_version: 1
measurement_time: 1000000000
operator_name: alice
data: {{four mounts, ranges, sources, two more}}
{APP}
end.

apparatus_measurement:
calibration_type: black_polar_fc
apparatus_version: 1
measurement_time: 1200000000
operator_name: bob
data:
{APP.replace("1140.0", "1141.0", 1)}
end.

apparatus_measurement:
calibration_type: black_polar_rc
apparatus_version: 1
measurement_time: 1000000000
operator_name: alice
data:
{APP}
end.

device_calibration:
device_id: 20MABNDA000123
calibration_type: black_polar_fc
apparatus_version: 1
calibration_time: 1100000000
operator_name: alice
data:
{SPOTS}
end.

device_calibration: {{the same camera, calibrated again}}
device_id: 20MABNDA000123
calibration_type: black_polar_fc
apparatus_version: 1
calibration_time: 1300000000
operator_name: bob
data:
{SPOTS2}
end.

device_calibration:
device_id: 20MABNDA000456
calibration_type: black_polar_rc
apparatus_version: 1
calibration_time: 1150000000
operator_name: alice
data:
{SPOTS3}
end.
"""


def _file(tmp_path, text, name="cal.txt"):
    p = tmp_path / name
    p.write_text(text)
    return p


def field_compiled_reader(text: str) -> list[dict]:
    """SPEC 4's model of the field's compiled reader: comments out, then per entry the
    title word, the four or five fields as word pairs in the field's order (labels
    ignored), `data:`, numbers up to `end.`."""
    words = re.sub(r"\{[^{}]*\}", " ", text).split()
    out, i = [], 0
    while i < len(words):
        title = words[i].rstrip(":")
        n = 5 if title == "device_calibration" else 4
        pairs = words[i + 1:i + 1 + 2 * n]
        assert words[i + 1 + 2 * n] == "data:", words[i:i + 2 + 2 * n]
        j = i + 2 + 2 * n
        k = words.index("end.", j)
        out.append({"title": title, "values": pairs[1::2],
                    "data": [float(w) for w in words[j:k]]})
        i = k + 1
    return out


def test_a_field_file_is_read_by_label_with_measurement_time(tmp_path):
    p = _file(tmp_path, FIELD_FILE)
    entries = read_database(p)
    assert [e.title for e in entries] == ["apparatus_measurement"] * 3 + ["device_calibration"] * 3
    assert entries[0].time == "1000000000" and not entries[0].warnings
    with pytest.raises(CalibrationFileError, match="several device calibrations"):
        load_calibration(p)
    # the latest calibration of a device, with the apparatus in force at that time
    app, meas, ae, de = load_calibration(p, device_id="20MABNDA000123")
    assert de.time == "1300000000" and meas.spots_um[0, 0, 0, 0] == 200
    assert ae.time == "1200000000" and app.ranges_z_mm[0] == 1141.0
    assert any("2 calibrations of 20MABNDA000123" in w for w in de.warnings)
    # an earlier one by its time: the apparatus measured before it
    _, meas, ae, de = load_calibration(p, device_id="20MABNDA000123", time="1100000000")
    assert meas.spots_um[0, 0, 0, 0] == 100 and ae.time == "1000000000"
    _, meas, _, de = load_calibration(p, calibration_type="black_polar_rc")
    assert de.fields["device_id"] == "20MABNDA000456"
    with pytest.raises(CalibrationFileError, match="no device_calibration with time '7'"):
        load_calibration(p, time="7")


def test_labels_in_any_order_either_time_label_unknown_fields_warned():
    text = f"""apparatus_measurement:
operator_name: carol
calibration_time: 5
apparatus_version: 2
calibration_type: blue_polar_fc
data:
{APP}
end.
device_calibration:
operator_name: carol
calibration_type: blue_polar_fc
temperature_c: 21.5
device_id: X1
calibration_time: 6
apparatus_version: 2
data:
{SPOTS}
end.
"""
    app_e, dev_e = select_calibration(parse_database(text))
    assert app_e.time == "5" and app_e.fields["apparatus_version"] == "2"
    assert dev_e.fields["device_id"] == "X1" and dev_e.time == "6"
    assert any("unknown field 'temperature_c'" in w for w in dev_e.warnings)
    assert not app_e.warnings


def test_the_lab_writes_what_the_fields_reader_takes(tmp_path, rng):
    app = note_apparatus()
    meas = Measurements(rng.normal(1500, 500, (2, 4, 4, 2)))
    text = calibration_text(app, meas, device_id="B44", calibration_type="black_polar_fc",
                            time_s=1700000000, operator_name="jdoe",
                            provenance="written by bcam-lab: seed 1 {x}")
    lines = [ln for ln in text.splitlines() if not ln.startswith("{")]
    assert lines[:5] == ["apparatus_measurement:", "calibration_type: black_polar_fc",
                         "apparatus_version: 1", "measurement_time: 1700000000",
                         "operator_name: jdoe"]
    k = lines.index("device_calibration:")
    assert lines[k:k + 6] == ["device_calibration:", "device_id: B44",
                              "calibration_type: black_polar_fc", "apparatus_version: 1",
                              "calibration_time: 1700000000", "operator_name: jdoe"]
    assert "{written by bcam-lab: seed 1 (x); um; near then far" in text
    got = field_compiled_reader(text)
    assert [g["values"] for g in got] == [["black_polar_fc", "1", "1700000000", "jdoe"],
                                          ["B44", "black_polar_fc", "1", "1700000000", "jdoe"]]
    assert np.allclose(got[1]["data"], meas.to_numbers(), atol=1e-4) and len(got[0]["data"]) == 48
    assert got[1]["values"][1] in CAMERA_TYPES
    # and this lab reads it back
    app2, meas2, _, _ = load_calibration(_file(tmp_path, text))
    assert np.allclose(app2.to_numbers(), app.to_numbers(), atol=1e-6)
    assert np.allclose(meas2.spots_um, meas.spots_um, atol=1e-4)
    with pytest.raises(ValueError, match="operator_name 'J Smith': expected one word"):
        calibration_text(app, meas, device_id="B44", calibration_type="black_polar_fc",
                         time_s=0, operator_name="J Smith")


def test_appending_keeps_every_other_byte(tmp_path, rng):
    p = _file(tmp_path, FIELD_FILE)
    before = p.read_bytes()
    meas = Measurements(rng.normal(1500, 500, (2, 4, 4, 2)))
    text = calibration_text(note_apparatus(), meas, device_id="VB9",
                            calibration_type="black_polar_fc", time_s=1000000000,
                            operator_name="bcam-lab")
    added = append_entries(p, text)
    after = p.read_bytes()
    assert after.startswith(before)
    # the apparatus entry equals the file's first one: only the device entry is added
    assert [e.title for e in added] == ["device_calibration"]
    _, got, _, de = load_calibration(p, device_id="VB9")
    assert np.allclose(got.spots_um, meas.spots_um, atol=1e-4)
    assert len(field_compiled_reader(after.decode())) == 7
    new = tmp_path / "new.txt"
    append_entries(new, text)  # a file that did not exist: created with both entries
    assert [e.title for e in read_database(new)] == ["apparatus_measurement",
                                                     "device_calibration"]
    bad = _file(tmp_path, "device_calibration:\ndevice_id: X\n", "bad.txt")
    with pytest.raises(CalibrationFileError, match="bad.txt"):
        append_entries(bad, text)
    assert bad.read_text() == "device_calibration:\ndevice_id: X\n"


def test_calibration_types_give_the_sensor_and_facing():
    assert resolve_sensor_code("black_polar_fc") == (1, [])
    assert resolve_sensor_code("black_polar_rc") == (-1, [])
    assert resolve_sensor_code("icx424_fc") == (2, [])
    assert resolve_sensor_code("icx424_rc", -2) == (-2, [])
    with pytest.raises(ValueError, match="contradict"):
        resolve_sensor_code("icx424_fc", 1)
    code, warns = resolve_sensor_code("bcam_camera")  # the lab's old type: not known
    assert code == 1 and "not a calibration type this lab knows" in warns[0]
    assert resolve_sensor_code("bcam_camera", -2) == (-2, [])  # an explicit code decides


GOOD = f"""apparatus_measurement:
calibration_type: black_polar_fc
apparatus_version: 1
measurement_time: 0
operator_name: me
data:
{APP}
end.
device_calibration:
device_id: X1
calibration_type: black_polar_fc
apparatus_version: 1
calibration_time: 0
operator_name: me
data:
{SPOTS}
end.
"""


@pytest.mark.parametrize("bad,needle", [
    (GOOD.replace(SPOTS, " ".join(["100"] * 63)), r"entry 2 .*'X1'.*63 numbers, expected 64"),
    (GOOD.replace("100 100 100 100 100", "100 100 1x0 100 100", 1), r"entry 2 .*line 16: data number 3 is '1x0', expected a number"),
    (GOOD.replace("device_id: X1\n", ""), r"entry 2 .*field 'device_id' is missing"),
    (GOOD.replace("operator_name: me\ndata:\n1", "operator_name: me\noperator_name: me\ndata:\n1", 1), r"entry 2 .*field 'operator_name' appears twice"),
    (GOOD.replace("operator_name: me\ndata:\n1", "operator_name me\ndata:\n1", 1), r"entry 2 .*expected a field 'label: value'"),
    (GOOD[: GOOD.rindex("end.")], r"no 'end.'"),
    (GOOD.replace("device_calibration:", "device_calibraton:"), r"line 9: expected an entry title"),
    (GOOD.replace("operator_name: me", "operator_name: {me", 1), r"line 5: comment '\{' is never closed"),
    (GOOD + "}\n", r"'\}' without an opening"),
    (GOOD.replace("apparatus_version: 1", "apparatus_version: 2", 1), r"no apparatus_measurement with calibration_type 'black_polar_fc' and apparatus_version '1'"),
])
def test_malformed(tmp_path, bad, needle):
    p = _file(tmp_path, bad)
    with pytest.raises(CalibrationFileError, match=needle) as e:
        load_calibration(p)
    assert str(p) in str(e.value)


def test_two_word_values_and_missing_times_are_warned():
    text = GOOD.replace("calibration_time: 0", "calibration_time: seed 1").replace(
        "measurement_time: 0\n", "")
    app_e, dev_e = select_calibration(parse_database(text))
    assert any("'seed 1': the field's software reads one word" in w for w in dev_e.warnings)
    assert any("no measurement_time or calibration_time" in w for w in app_e.warnings)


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
