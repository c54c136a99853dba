"""`bcam-lab regress`: a reference set's images analysed again and refitted, each spot and
each constant against what the set expects and against the truth.

Order of calls: `regress(load_reference(folder), threshold=..., spots=...)` -> `Regression`:
1. every image of the set (`lab.reference_sets`): its files' SHA-256 against the set's (a
   changed file is a finding; it is analysed as it is now), then its spot: by the lab's
   analysis (`lab.measure.spot_of`, the set's threshold or the one given) or, with spots
   from `read_field_lines(path)`, another program's (the field's text line per image);
2. each spot against its expected spot: moved beyond its tolerance is a finding, with the
   move in um and in its seed-to-seed sigmas; and against its true light centroid (the
   distance before and after, so a move says whether it went towards the truth);
3. a calibration set: the spots refitted by the procedure's own analysis
   (`lab.analysis.analyse`, with the apparatus as the set's CMM measured it and the
   options of its error model), each method's nine constants against the expectation (the same way) and
   the truth (in the method's own stated sigma too); a method refused where it fitted,
   or the reverse, is a finding;
4. with render=True, `lab.rerender` renders every image again and compares it (exact
   bytes or statistics, by the set's stamp).
`regression.to_json()`, `text_report(regression)` and `junit_xml(regression)` present it;
`run_regress(folder, ...)` is the command: load, regress, write the --junit file.
`regression.passed` is False when anything moved (`bcam-lab regress` then exits 1; bad
input is a `RegressInputError` or `ReferenceError`, exit 2). It writes no file.
"""
from __future__ import annotations

import os
import time
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.atomic import write_bytes_atomic
from virtual_bench.core.bench import bench_from_dict
from virtual_bench.core.error_model import ErrorModel
from virtual_bench.core.images import ImageFileError, read_image, sha256_image
from virtual_bench.core.reading import MAX_JSON_BYTES, open_regular
from virtual_bench.core.spots import MISSING_SPOT, parse_threshold

from .analysis import analyse
from .calibration import analysis_options, check_sensor_code
from .measure import TOUCHES, for_fits, spot_of
from .reference_sets import Reference, apparatus_of, load_reference
from .results import Calibration

#: Half the last digit of the field's text line (%.2f um): spots read from one are compared
#: with their tolerance widened by it, and constants refitted from them with theirs
#: widened by ROUNDING_SIGMAS times what rounding every data spot to it moves them by
#: (uniform errors of +-FIELD_LINE_QUANTUM_UM, through each fit's Jacobian).
FIELD_LINE_QUANTUM_UM = 0.005
ROUNDING_SIGMAS = 4.0
KINDS = ("file", "spot", "constant", "method", "render")


class RegressInputError(ValueError):
    """Bad input to a regression (a spots file, a threshold); names the file and field."""


@dataclass
class Check:
    """One compared quantity: kind (KINDS), name (an image, or "joint F"), whether it
    moved beyond its tolerance, a one-line detail and its numbers."""

    kind: str
    name: str
    moved: bool
    detail: str
    values: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"kind": self.kind, "name": self.name, "moved": self.moved,
                "detail": self.detail, **self.values}


@dataclass
class Regression:
    """A set regressed: what was analysed how, and every check."""

    set_name: str
    folder: str
    analysis: str
    checks: list[Check] = field(default_factory=list)
    seconds: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def findings(self) -> list[Check]:
        return [c for c in self.checks if c.moved]

    @property
    def passed(self) -> bool:
        return not self.findings

    def to_json(self) -> dict:
        return {"set": self.set_name, "folder": self.folder, "analysis": self.analysis,
                "passed": self.passed, "checks": len(self.checks),
                "moved": [c.to_json() for c in self.findings], "notes": self.notes,
                "all": [c.to_json() for c in self.checks], "seconds": round(self.seconds, 2)}


def read_field_lines(path: str) -> dict[str, tuple]:
    """{image stem: the first spot's six numbers (x_um, y_um, pixels, peak, accuracy_um,
    threshold)} of a file of the field's text lines (`core.spots.field_line`: an image
    name, then six numbers per spot; `#` lines and blank lines skipped). The name may
    carry a folder and an extension (matched by its stem). RegressInputError names the
    file, the line and the field."""
    try:
        with open_regular(path, "r", encoding="utf-8-sig", errors="replace",
                          max_bytes=MAX_JSON_BYTES) as f:  # a BOM is no part of a name
            lines = f.read().splitlines()
    except OSError as e:
        raise RegressInputError(f"{path}: cannot read: {e.strerror}") from None
    out: dict[str, tuple] = {}
    fields = ("x", "y", "pixels", "peak", "accuracy", "threshold")
    for n, line in enumerate(lines, 1):
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        if len(words) < 7 or (len(words) - 1) % 6:
            raise RegressInputError(f"{path} line {n}: {len(words) - 1} numbers after the "
                                    "image name, expected 6 per spot (x y pixels peak "
                                    "accuracy threshold)")
        nums = []
        for i, w in enumerate(words[1:7]):
            try:
                nums.append(float(w))
            except ValueError:
                raise RegressInputError(f"{path} line {n}: field {fields[i]} of spot 1 is "
                                        f"{w[:40]!r}, expected a number") from None
            if not np.isfinite(nums[-1]) or abs(nums[-1]) > 1e9:  # int() of them fails
                raise RegressInputError(f"{path} line {n}: field {fields[i]} of spot 1 is "
                                        f"{w[:40]!r}, expected a finite number")
        stem = os.path.splitext(os.path.basename(words[0]))[0]
        if stem in out:
            raise RegressInputError(f"{path} line {n}: a second line for image {stem}")
        out[stem] = tuple(nums)
    return out


def _sha256(path: str) -> str | None:
    try:
        return sha256_image(path)
    except OSError:
        return None


def _file_checks(ref: Reference) -> list[Check]:
    """Each image's files against the SHA-256 the set recorded (a finding if changed)."""
    out = []
    for name, e in ref.images.items():
        changed = [f for f, want in e["sha256"].items()
                   if _sha256(os.path.join(ref.folder, "images", f)) != want]
        out.append(Check("file", name, bool(changed),
                         f"{', '.join('images/' + f for f in changed)}: the bytes differ from "
                         "the set's (SHA-256): the image is not the set's any more"
                         if changed else "the set's bytes", {"changed_files": changed}))
    return out


def _analysed_spots(ref: Reference, threshold: str) -> dict[str, dict]:
    """{image: the lab's spot (lab.measure.spot_of)} of every image of the set, read as it
    is now; ReferenceError-like RegressInputError for an image that cannot be read."""
    out = {}
    for name, e in ref.images.items():
        path = os.path.join(ref.folder, e["file"])
        try:
            img = read_image(path)
        except ImageFileError as err:
            raise RegressInputError(str(err)) from None
        out[name] = spot_of(img, threshold=threshold)
    return out


def _outside_spots(ref: Reference, lines: dict[str, tuple], path: str) -> dict[str, dict]:
    """{image: spot dict} from another program's field lines; every image of the set
    needs a line (RegressInputError naming the first missing)."""
    missing = [n for n in ref.images if n not in lines]
    if missing:
        raise RegressInputError(f"{path}: no line for {len(missing)} of the set's "
                                f"{len(ref.images)} images, the first {missing[0]}")
    out = {}
    for name in ref.images:
        v = lines[name]
        found = tuple(v) != MISSING_SPOT and v[2] > 0
        out[name] = {"x_um": v[0] if found else None, "y_um": v[1] if found else None,
                     "num_pixels": int(v[2]), "peak": int(v[3]), "accuracy_um": v[4],
                     "threshold": int(v[5]),
                     "touches_bounds": ref.images[name]["spot"].get("touches_bounds")}
    return out


def _spot_check(name: str, e: dict, spot: dict, widen_um: float) -> Check:
    """One image's spot against its expectation and its truth (module docstring, step 2)."""
    want = np.array([e["spot"]["x_um"], e["spot"]["y_um"]], float)
    got = np.array([np.nan if spot["x_um"] is None else spot["x_um"],
                    np.nan if spot["y_um"] is None else spot["y_um"]])
    tol = np.array(e["tolerance_um"], float) + widen_um
    sigma = np.array([np.nan if s is None else s for s in e.get("spread_um", [None, None])],
                     float)
    truth = np.array(e["truth_um"], float)
    values = {"spot_um": got.tolist(), "expected_um": want.tolist(),
              "tolerance_um": tol.tolist(), "spread_um": sigma.tolist(),
              "truth_um": truth.tolist()}
    if not np.all(np.isfinite(got)) or not np.all(np.isfinite(want)):
        same = np.isfinite(got).all() == np.isfinite(want).all()
        what = "no spot" if not np.isfinite(got).all() else f"a spot at {got.round(3)} um"
        return Check("spot", name, not same, f"{what}; the set expects "
                     f"{'no spot' if not np.isfinite(want).all() else want.round(3)}", values)
    d = got - want
    ds = d / sigma
    before, after = np.hypot(*((want - truth) / sigma)), np.hypot(*((got - truth) / sigma))
    values.update(moved_um=d.tolist(), moved_sigma=ds.tolist(),
                  from_truth_um=(got - truth).tolist(),
                  expected_from_truth_um=(want - truth).tolist(),
                  from_truth_sigma=float(after), expected_from_truth_sigma=float(before))
    moved = bool(np.any(np.abs(d) > tol))
    if not moved:
        return Check("spot", name, False, f"within {tol.round(4)} um", values)
    way = "towards" if after < before else "away from"
    return Check("spot", name, True,
                 f"moved ({d[0]:+.4f}, {d[1]:+.4f}) um = ({ds[0]:+.2f}, {ds[1]:+.2f}) sigma "
                 f"(tolerance {tol[0]:.4f}, {tol[1]:.4f} um); {way} the truth: "
                 f"{before:.2f} -> {after:.2f} sigma from it", values)


def _refit(ref: Reference, spots: dict[str, dict], threshold: str) -> Calibration:
    """The set's calibration fitted again from spots (module docstring, step 3): the
    apparatus as the set's CMM measured it, the analysis options of its error model
    (`lab.calibration.analysis_options`), its seed and sensor code; a spot that touches
    the analysis bounds is left out, as the procedure does."""
    try:  # the set's own files, read: what is malformed there is bad input, not a finding
        bench = bench_from_dict(ref.session["bench"],
                                source=os.path.join(ref.folder, "session.json"))
        truth = ref.constants["truth"]
        plan = Calibration.from_json(ref.calibration).plan
        measured = {s.name: (np.nan, np.nan) if spots[s.name]["x_um"] is None
                    else (spots[s.name]["x_um"], spots[s.name]["y_um"]) for s in plan}
        excluded = {s.name: TOUCHES for s in plan if spots[s.name].get("touches_bounds")}
        options = analysis_options(ErrorModel.from_json(ref.session["errors"]), truth)
        apparatus = apparatus_of(truth["apparatus_cmm_numbers"], bench)
        nominal = bench["source_block"]["sources_xy_global_mm"]
        code = check_sensor_code(bench["camera"]["sensor"], int(ref.data["fit"]["sensor_code"]))
        seed = int(ref.session["seed"])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, OverflowError) as e:
        raise RegressInputError(f"{ref.folder}: a session file of the set (session.json, "
                                f"calibration.json, constants.json) is malformed: "
                                f"{type(e).__name__}: {str(e)[:200]}") from None
    return analyse(for_fits(measured, excluded), excluded, plan, apparatus, sensor_code=code,
                   nominal_xy_mm=nominal, seed=seed, measured=measured, threshold=threshold,
                   **options)


def _amount(x: float, c: nine.Constant) -> str:
    """A constant's value or change in its printed unit (D x 1e-3)."""
    return f"{x * c.print_scale:+.5g} {c.unit or 'e-3'}"


def _constant_check(method: str, c: nine.Constant, value: float, e: dict,
                    widen: float = 0.0) -> Check:
    """One constant of one method against its expectation (its tolerance widened by widen)
    and its truth."""
    e = dict(e, tolerance=e["tolerance"] + widen)
    d = value - e["expected"]
    spread, stated = e.get("spread") or 0.0, e.get("stated_sigma") or 0.0
    ds = d / spread if spread > 0 else (0.0 if d == 0 else float("inf"))
    before = (e["expected"] - e["truth"]) / stated if stated > 0 else float("nan")
    after = (value - e["truth"]) / stated if stated > 0 else float("nan")
    values = {"value": value, "expected": e["expected"], "moved": d, "moved_sigma": ds,
              "tolerance": e["tolerance"], "spread": spread, "truth": e["truth"],
              "from_truth": value - e["truth"], "from_truth_stated_sigma": after,
              "expected_from_truth_stated_sigma": before, "unit": c.unit}
    name = f"{method} {c.name}"
    if abs(d) <= e["tolerance"]:
        return Check("constant", name, False, f"within {_amount(e['tolerance'], c)}", values)
    way = "towards" if abs(after) < abs(before) else "away from"
    return Check("constant", name, True,
                 f"moved {_amount(d, c)} = {ds:+.2f} sigma (tolerance "
                 f"{_amount(e['tolerance'], c)}); {way} the truth: {before:+.2f} -> "
                 f"{after:+.2f} of its stated sigma", values)


def _rounding_widths(fit, quantum_um: float) -> np.ndarray:
    """(9,) ROUNDING_SIGMAS x the standard deviation that rounding each of the 64 data
    numbers to +-quantum_um (uniform) gives fit's constants (its `jacobian_spots`)."""
    if not quantum_um or getattr(fit, "jacobian_spots", None) is None:
        return np.zeros(9)
    J = np.nan_to_num(np.asarray(fit.jacobian_spots, float)[:9])
    return ROUNDING_SIGMAS * quantum_um / np.sqrt(3.0) * np.sqrt((J ** 2).sum(axis=1))


def _fit_checks(ref: Reference, spots: dict[str, dict], threshold: str,
                quantum_um: float = 0.0) -> list[Check]:
    """Step 3 of the module docstring: the refit's methods and constants; quantum_um: the
    spots' rounding (another program's field lines), which widens the constants'
    tolerances (`_rounding_widths`)."""
    try:
        cal = _refit(ref, spots, threshold)
    except RegressInputError:  # the set's files, not the refit
        raise
    except ValueError as e:
        return [Check("method", "refit", True, f"the refit failed: {e}")]
    expected, out = ref.data["constants"], []
    refused_then = ref.data["fit"].get("refused", {})
    for m in sorted(set(expected) | set(cal.fits) | set(refused_then)):
        if (m in expected) != (m in cal.fits):
            why = cal.refused.get(m, "") if m in expected else refused_then.get(m, "")
            out.append(Check("method", m, True, f"refused now ({why})" if m in expected
                             else f"fits now; the set's was refused ({why})"))
            continue
        if m not in expected:
            out.append(Check("method", m, False, "refused, as in the set"))
            continue
        first = np.array([expected[m][n]["expected"] for n in nine.NAMES])
        v = first + nine.difference(cal.fits[m].constants(), first)  # D's sign as the set's
        widen = _rounding_widths(cal.fits[m], quantum_um)
        out += [_constant_check(m, c, float(v[i]), expected[m][c.name], float(widen[i]))
                for i, c in enumerate(nine.CONSTANTS)]
        then = sorted(ref.data["fit"].get("rejected", {}).get(m, []))
        now = sorted(cal.fits[m].rejected_spots)
        out.append(Check("method", f"{m} rejected spots", now != then,
                         f"rejects {now or 'none'}; the set's rejected {then or 'none'}"))
    return out


def regress(ref: Reference, *, threshold: str | None = None,
            spots: dict[str, tuple] | None = None, spots_path: str | None = None,
            render_checks=None) -> Regression:
    """The regression of one set (module docstring). threshold: the analysis's (default
    the set's); spots: another program's (`read_field_lines`) instead of the lab's
    analysis, from spots_path; render_checks: a function ref -> (checks, notes) (e.g.
    `lab.rerender.render_checks`) run last. RegressInputError for bad input."""
    t0 = time.perf_counter()
    thr = threshold or ref.data["settings"]["threshold"]
    try:
        parse_threshold(thr)
    except ValueError as e:
        raise RegressInputError(f"--threshold: {e}") from None
    analysis = (f"spots from {spots_path} (another program's)" if spots is not None
                else f"the lab's analysis, threshold {thr!r}")
    reg = Regression(ref.data["name"], ref.folder, analysis)
    reg.checks += _file_checks(ref)
    found = _outside_spots(ref, spots, spots_path or "spots") if spots is not None \
        else _analysed_spots(ref, thr)
    widen = FIELD_LINE_QUANTUM_UM if spots is not None else 0.0
    reg.checks += [_spot_check(n, e, found[n], widen) for n, e in ref.images.items()]
    if ref.kind == "calibration":
        reg.checks += _fit_checks(ref, found, ref.data["settings"]["threshold"]
                                  if spots is not None else thr, quantum_um=widen)
    if render_checks is not None:
        checks, notes = render_checks(ref)
        reg.checks += checks
        reg.notes += notes
    reg.seconds = time.perf_counter() - t0
    return reg


def run_regress(set_dir: str, *, threshold: str | None = None, spots_from: str | None = None,
                render_checks=None, junit: str | None = None) -> Regression:
    """`bcam-lab regress`: the junit path checked first (a file in an existing folder,
    new or a report regress wrote: `check_junit`), the set loaded, the spots file read,
    `regress`, then the JUnit report written (the only file). ReferenceError or
    RegressInputError (ValueErrors) for bad input."""
    if junit:
        check_junit(junit)
    ref = load_reference(set_dir)
    spots = read_field_lines(spots_from) if spots_from else None
    reg = regress(ref, threshold=threshold, spots=spots, spots_path=spots_from,
                  render_checks=render_checks)
    if junit:
        write_bytes_atomic(junit, junit_xml(reg))
    return reg


#: How a JUnit report of regress begins (after its XML declaration): the only file that
#: --junit replaces.
JUNIT_ROOT = b'<testsuites name="bcam-lab regress"'


def check_junit(path: str) -> None:
    """RegressInputError unless path may take the JUnit report: a new file in an existing
    folder, or a report regress wrote before (replaced); any other file is never
    overwritten."""
    if os.path.isdir(path) or not os.path.isdir(os.path.dirname(os.path.abspath(path))):
        raise RegressInputError(f"--junit {path}: expected a file in an existing folder")
    if not os.path.lexists(path):
        return
    head = b""
    if not os.path.islink(path) and os.path.isfile(path):
        try:
            with open(path, "rb") as f:
                head = f.read(200)
        except OSError as e:
            raise RegressInputError(f"--junit {path}: unreadable: {e.strerror}") from None
    if JUNIT_ROOT not in head:
        raise RegressInputError(f"--junit {path}: exists and is not a report of bcam-lab "
                                "regress; it is never overwritten: choose another file")


def text_report(reg: Regression) -> str:
    """What a person reads: the set, the analysis, each finding, the verdict."""
    n = {k: sum(c.kind == k for c in reg.checks) for k in KINDS}
    lines = [f"regress {reg.folder} (set {reg.set_name}): {reg.analysis}; "
             + ", ".join(f"{v} {k} checks" for k, v in n.items() if v)]
    lines += [f"  note: {t}" for t in reg.notes]
    lines += [f"  MOVED {c.kind} {c.name}: {c.detail}" for c in reg.findings]
    lines.append(f"{'PASS' if reg.passed else 'FAIL'}: {len(reg.findings)} of "
                 f"{len(reg.checks)} checks moved beyond their tolerance")
    return "\n".join(lines) + "\n"


def junit_xml(reg: Regression) -> bytes:
    """JUnit XML (one testsuite per set, one testcase per check, a failure per finding)
    for a CI's test report."""
    suites = ET.Element("testsuites", name="bcam-lab regress", tests=str(len(reg.checks)),
                        failures=str(len(reg.findings)))
    suite = ET.SubElement(suites, "testsuite", name=reg.set_name, tests=str(len(reg.checks)),
                          failures=str(len(reg.findings)), errors="0",
                          time=f"{reg.seconds:.3f}")
    ET.SubElement(ET.SubElement(suite, "properties"), "property", name="analysis",
                  value=reg.analysis)
    for c in reg.checks:
        case = ET.SubElement(suite, "testcase", classname=f"{reg.set_name}.{c.kind}",
                             name=c.name, time="0")
        if c.moved:
            ET.SubElement(case, "failure", message=c.detail, type="moved").text = c.detail
    return ET.tostring(suites, encoding="utf-8", xml_declaration=True)
