"""The lab's own result files given back to it, checked before anything is drawn from them.

Order of calls: `results.load_run` reads calibration.json and constants.json and calls
`check_calibration(d)` and `check_constants(d)` (with `results.Calibration.from_json`'s
own shape checks), `results.load_job` reads job.json and calls `check_job(d)`; each raises
ValueError naming the field and what was expected, which the loader prefixes with the
file. What is checked is what `report` and `reanalyse` read: types, shapes, counts, the
names the report looks up (methods, error terms, Freiburg setups), words free of control
characters, sigmas not negative. A number's size is the file's: a finite number is
printed as the file holds it. The lab writes null for a number it could not state
(`core.atomic.jsonable`); a list the report computes with holds none.
"""
from __future__ import annotations

from virtual_bench.core.apparatus import ORIENTATIONS_DEG
from virtual_bench.core.error_model import BY_NAME
from virtual_bench.core.thresholds import parse_threshold

from .accuracy import SETUP_NAMES
from .fit import ALL_METHODS
from .inputs import SEED_RANGE

MAX_TEXT = 1000  # characters of a name or word the report prints
MIN_F_MM = 1e-3  # a camera's CCD-to-pivot distance, at least (a BCAM's is ~75 mm)
COV_ROUNDING = 1e-9  # a covariance's diagonal may fall this far below 0 by rounding
#: the methods a budget cell is named by (and the analytic fit minus the global one)
CELL_METHODS = (*ALL_METHODS, "analytic-global")


def _shown(value) -> str:
    return repr(value)[:60]


def number(value, where: str, *, low: float | None = None) -> float:
    """value as a float: a JSON number (not a bool, not null), >= low when given."""
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ValueError(f"{where} is {_shown(value)}, expected a number")
    if low is not None and value < low:
        raise ValueError(f"{where} is {value!r}, expected a number >= {low:g}")
    return float(value)


def numbers(value, n: int, where: str, *, low: float | None = None) -> None:
    """A list of n numbers (`number`)."""
    if not isinstance(value, list) or len(value) != n:
        raise ValueError(f"{where} is {_shown(value)}, expected a list of {n} numbers")
    for i, v in enumerate(value):
        number(v, f"{where}[{i}]", low=low)


def integer(value, where: str, low: int, high: int) -> int:
    """A JSON integer (not a bool) in low..high."""
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= high:
        raise ValueError(f"{where} is {_shown(value)}, expected an integer {low} to {high}")
    return value


def text(value, where: str, *, empty: bool = False) -> str:
    """A string of printable characters (no control character, no line break), 1 to
    MAX_TEXT of them (0 with empty: a bench's name may be ""): a name the report
    prints."""
    if not isinstance(value, str) or not (value or empty) or not value.isprintable() \
            or len(value) > MAX_TEXT:
        raise ValueError(f"{where} is {_shown(value)}, expected printable text of "
                         f"{0 if empty else 1} to {MAX_TEXT} characters")
    return value


def obj(value, where: str, *, keys=None) -> dict:
    """A JSON object; keys: the names its keys must be among."""
    if not isinstance(value, dict):
        raise ValueError(f"{where} is {_shown(value)}, expected an object")
    for k in value:
        if keys is not None and k not in keys:
            raise ValueError(f"{where} holds {_shown(k)}, expected keys among "
                             f"{', '.join(keys)}")
        text(k, f"{where} key")
    return value


def _rms(e, where: str) -> None:
    """A Freiburg test's figures of one method (measured or predicted): its two RMS."""
    obj(e, where)
    for k in ("sagitta_rms_urad", "absolute_rms_urad"):
        number(e.get(k), f"{where}.{k}", low=0.0)


def _cell(cell, where: str) -> None:
    """A budget cell: {"constants": 9 numbers, and per Freiburg setup its two RMS}."""
    obj(cell, where)
    numbers(cell.get("constants"), 9, f"{where}.constants")
    for s in SETUP_NAMES:
        if s in cell:
            _rms(cell[s], f"{where}.{s}")


def check_budget(b) -> None:
    """job.json's error budget (`lab.budget.gather_budget`), as the report reads it."""
    obj(b, "budget")
    integer(b.get("seed"), "budget.seed", *SEED_RANGE)
    integer(b.get("draws"), "budget.draws", 1, 10**6)
    if "pairings" in b:
        integer(b["pairings"], "budget.pairings", 1, 10**6)
    terms = b.get("terms")
    if not isinstance(terms, list) or not all(isinstance(t, str) and t in BY_NAME
                                              for t in terms):
        raise ValueError(f"budget.terms is {_shown(terms)}, expected a list of the error "
                         f"model's terms ({', '.join(BY_NAME)})")
    rows = obj(b.get("rows"), "budget.rows", keys=tuple(BY_NAME))
    for t in terms:
        for m, cell in obj(rows.get(t), f"budget.rows.{t}", keys=CELL_METHODS).items():
            _cell(cell, f"budget.rows.{t}.{m}")
    for key in ("total", "quadrature"):
        for m, cell in obj(b.get(key), f"budget.{key}", keys=CELL_METHODS).items():
            _cell(cell, f"budget.{key}.{m}")
    for name, cells in obj(b.get("bias"), "budget.bias").items():
        for m, cell in obj(cells, f"budget.bias.{name}", keys=CELL_METHODS).items():
            _cell(cell, f"budget.bias.{name}.{m}")


def check_job(j: dict) -> None:
    """job.json (`results.Job.to_json`): its words, counts, seconds, repeatability and
    error budget."""
    integer(j.get("seed"), "seed", *SEED_RANGE)
    for key in ("camera_id", "bench_name", "kind"):
        text(j.get(key), key, empty=key == "bench_name")  # a bench's name may be ""
    if j.get("images_taken") is not None:
        integer(j["images_taken"], "images_taken", 0, 10**6)
    for k, v in obj(j.get("timings_s", {}), "timings_s").items():
        number(v, f"timings_s.{k}", low=0.0)
    if j.get("repeatability") is not None:
        for m, v in obj(j["repeatability"], "repeatability", keys=ALL_METHODS).items():
            numbers(v, 9, f"repeatability.{m}")
    if j.get("budget") is not None:
        check_budget(j["budget"])


def _observability(o, where: str) -> None:
    obj(o, where)
    if o.get("condition_number") is not None:  # null: a singular one (inf)
        number(o["condition_number"], f"{where}.condition_number", low=0.0)
    weakest = o.get("weakest", [])
    if not isinstance(weakest, list):
        raise ValueError(f"{where}.weakest is {_shown(weakest)}, expected a list")
    for i, w in enumerate(weakest):
        obj(w, f"{where}.weakest[{i}]")
        number(w.get("eigenvalue"), f"{where}.weakest[{i}].eigenvalue")
        text(w.get("combination"), f"{where}.weakest[{i}].combination")


def _shot(shot, where: str) -> None:
    """A plan's shot (`lab.plan.Shot.to_json`): its name, step, pose and stage."""
    obj(shot, where)
    for k in ("name", "step", "range"):
        text(shot.get(k), f"{where}.{k}")
    if shot.get("orientation_deg") not in ORIENTATIONS_DEG or isinstance(
            shot.get("orientation_deg"), bool):
        raise ValueError(f"{where}.orientation_deg is {_shown(shot.get('orientation_deg'))}, "
                         f"expected one of {', '.join(map(str, ORIENTATIONS_DEG))}")
    integer(shot.get("source_id"), f"{where}.source_id", 0, 10**6)
    numbers(shot.get("stage_mm"), 2, f"{where}.stage_mm")


def check_calibration(d: dict) -> None:
    """calibration.json (`results.Calibration.to_json`): what its own shape checks leave
    (`Calibration.from_json`, `FitResult.from_json`): the plan, the threshold, the
    methods' names, the sigmas' signs, the observability the report prints."""
    text(d.get("device_id"), "device_id")
    if not isinstance(d.get("plan"), list) or not d["plan"]:
        raise ValueError(f"plan is {_shown(d.get('plan'))}, expected the list of shots")
    for i, shot in enumerate(d["plan"]):
        _shot(shot, f"plan[{i}]")
    number(d.get("rotation_bias_mrad"), "rotation_bias_mrad")
    number(d.get("rotation_bias_sigma_mrad"), "rotation_bias_sigma_mrad", low=0.0)
    if d.get("granite_track_mrad") is not None:
        number(d["granite_track_mrad"], "granite_track_mrad")
    try:
        parse_threshold(text(d.get("threshold"), "threshold"))
    except ValueError as e:
        raise ValueError(f"threshold: {e}") from None
    for m, f in obj(d.get("fits"), "fits", keys=ALL_METHODS).items():
        obj(f, f"fits.{m}")
        if f.get("method") != m:
            raise ValueError(f"fits.{m}.method is {_shown(f.get('method'))}, expected "
                             f"{m!r} (the key it is saved under)")
        consts = obj(f.get("constants"), f"fits.{m}.constants")
        number(consts.get("ccd_to_pivot_mm"), f"fits.{m}.constants.ccd_to_pivot_mm",
               low=MIN_F_MM)
        for k, v in obj(f.get("sigma"), f"fits.{m}.sigma").items():
            for i, x in enumerate(v if isinstance(v, list) else [v]):
                number(x, f"fits.{m}.sigma.{k}" + (f"[{i}]" if isinstance(v, list) else ""),
                       low=0.0)
        cov = f.get("covariance")
        if isinstance(cov, list) and len(cov) == 9 and all(isinstance(r, list) and len(r) == 9
                                                           for r in cov):
            for i in range(9):  # rounding leaves a fixed constant's ~-1e-20 (sigma clips it)
                number(cov[i][i], f"fits.{m}.covariance[{i}][{i}]", low=-COV_ROUNDING)
        if f.get("observability") is not None:
            _observability(f["observability"], f"fits.{m}.observability")
    if d.get("spot_noise") is not None:
        sigma = obj(d["spot_noise"], "spot_noise").get("sigma_um")
        if not isinstance(sigma, list) or len(sigma) != 2:
            raise ValueError(f"spot_noise.sigma_um is {_shown(sigma)}, expected 2 ranges' "
                             "(x, y)")
        for r, row in enumerate(sigma):
            numbers(row, 2, f"spot_noise.sigma_um[{r}]", low=0.0)


def check_constants(c: dict) -> None:
    """constants.json (`results.CalibrationRun.constants_json`): the seed, the truth's
    kind, the Freiburg tests' setups and the RMS figures the report prints."""
    integer(c.get("seed"), "seed", *SEED_RANGE)
    obj(c.get("truth"), "truth")
    if c.get("freiburg") is None:
        return
    for s, test in obj(c["freiburg"], "freiburg", keys=SETUP_NAMES).items():
        obj(test, f"freiburg.{s}")
        for part in ("measured", "predicted"):
            where = f"freiburg.{s}.{part}"
            for m, e in obj(test.get(part), where, keys=ALL_METHODS).items():
                _rms(e, f"{where}.{m}")
