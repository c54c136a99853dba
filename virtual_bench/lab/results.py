"""The values of the arrows, typed: a calibration, a run with its truth, a job; saved to and
loaded from a session folder, so that a report can be redrawn from the folder alone.

Order of calls: `lab.calibration` builds a `Calibration` (plan -> spots -> measurements ->
fits) and a `CalibrationRun` (the calibration with its truth, accuracy tests and timings);
`lab.job` a `Job` (the run, its repeat and its error budget). `save_run(folder, run)` writes
calibration.json (every arrow: plan, spots, apparatus, measurements, each fit with its
covariance and residuals) and constants.json (the public result); `load_run(folder)` and
`load_job(folder)` read them back. Nothing here computes a result.

Those two files hold only what the session's images and settings determine, so that a
resumed session writes them byte for byte as an uninterrupted one would; what belongs to
one process (the seconds each stage took, how many images this run took) goes to
job.json (`save_job`).
"""
from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field

import numpy as np

from virtual_bench.core import constants as nine

from virtual_bench.core.apparatus import Apparatus, Measurements
from virtual_bench.core.apparatus_errors import ApparatusSpec
from virtual_bench.core.atomic import write_json_atomic
from virtual_bench.core.reading import load_json

from solvers.result import FitResult

from .accuracy import AccuracyTest
from .block_calibration import Magnifications
from .fit import result_json
from .measure import data_spots
from .plan import Shot
from .result_checks import check_calibration, check_constants, check_job
from .uncertainty import SpotNoise

CALIBRATION_FILE, CONSTANTS_FILE, JOB_FILE = "calibration.json", "constants.json", "job.json"


PASS, WARN, FAIL = "PASS", "WARN", "FAIL"


@dataclass(frozen=True)
class Check:
    """One check of `lab.verdict`: its name, PASS/WARN/FAIL, the measured value, the limit, and what it says."""

    name: str
    status: str
    value: float | None
    limit: str
    detail: str

    def to_json(self) -> dict:
        return {"name": self.name, "status": self.status, "value": self.value,
                "limit": self.limit, "detail": self.detail}


@dataclass
class Verdict:
    """All the checks of one calibration."""

    checks: list[Check] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return all(c.status != FAIL for c in self.checks)

    def to_json(self) -> dict:
        return {"pass": self.passed, "checks": [c.to_json() for c in self.checks]}

    @classmethod
    def from_json(cls, d: dict) -> "Verdict":
        return cls([Check(**c) for c in d["checks"]])

    def summary(self) -> str:
        """One line: PASS or FAIL and the count of each status."""
        n = {s: sum(c.status == s for c in self.checks) for s in (PASS, WARN, FAIL)}
        return (f"{'PASS' if self.passed else 'FAIL'} ({n[PASS]} checks pass, {n[WARN]} warn, "
                f"{n[FAIL]} fail)")


def _json_or_none(x):
    return None if x is None else x.to_json()


class ResultsError(ValueError):
    """A session folder whose result files are missing or malformed; names the file."""


@dataclass
class Calibration:
    """The procedure's arrows for one camera, from the plan to the fits.

    spots: {shot name: (x_um, y_um)} of every shot, as measured (NaN: no spot);
    excluded_spots: {shot name: why} of those left out of every fit (they touch the
    analysis bounds); measurements: what the fits were given (NaN where left out);
    refused: {method: why} of the methods that could not fit; block_xy_mm: (4, 2) the
    sources as the block calibration placed them (or the truth where that step was off);
    apparatus: what the fits were given (the CMM's balls, the block, the rotation bias);
    threshold: the analysis threshold of every spot. taken: the images this process took
    (the rest were in the session already; not saved with the calibration, see the module
    docstring; None when loaded)."""

    plan: list[Shot]
    spots: dict[str, tuple[float, float]]
    taken: int | None
    magnifications: Magnifications | None  # None: the block calibration was given
    block_xy_mm: np.ndarray
    rotation_bias_mrad: float
    rotation_bias_sigma_mrad: float
    granite_track_mrad: float | None
    apparatus: Apparatus
    measurements: Measurements
    fits: dict[str, FitResult]
    spot_noise: SpotNoise | None = None
    spec: ApparatusSpec | None = None
    verdict: Verdict | None = None
    excluded_spots: dict[str, str] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)
    threshold: str = "10 #"
    #: (64, 64) um^2 the stated apparatus and placement errors as moves of the 64 numbers
    #: (for the verdict; not saved: it is derived)
    numbers_covariance: np.ndarray | None = field(default=None, repr=False, compare=False)

    def raw_measurements(self) -> Measurements:
        """The 64 numbers as measured, those left out of the fits included (what a
        database file holds: the field's format has no missing spot)."""
        return Measurements(data_spots(self.spots, self.plan, self.apparatus.source_ids))

    def to_json(self) -> dict:
        return {"plan": [s.to_json() for s in self.plan],
                "spots": {k: list(v) for k, v in self.spots.items()},
                "magnifications": _json_or_none(self.magnifications),
                "block_xy_mm": np.asarray(self.block_xy_mm).tolist(),
                "rotation_bias_mrad": self.rotation_bias_mrad,
                "rotation_bias_sigma_mrad": self.rotation_bias_sigma_mrad,
                "granite_track_mrad": self.granite_track_mrad,
                "apparatus": {"numbers": self.apparatus.to_numbers().tolist(),
                              "source_ids": list(self.apparatus.source_ids)},
                "measurements_um": self.measurements.to_numbers().tolist(),
                "fits": {m: f.to_json() for m, f in self.fits.items()},
                "spot_noise": None if self.spot_noise is None else self.spot_noise.to_json(),
                "apparatus_spec": None if self.spec is None else asdict(self.spec),
                "verdict": None if self.verdict is None else self.verdict.to_json(),
                "excluded_spots": dict(self.excluded_spots), "refused": dict(self.refused),
                "threshold": self.threshold}

    @classmethod
    def from_json(cls, d: dict) -> "Calibration":
        plan = [Shot(s["name"], s["step"], int(s["orientation_deg"]), s["range"],
                     int(s["source_id"]), tuple(s["stage_mm"])) for s in d["plan"]]
        app = Apparatus.from_numbers(d["apparatus"]["numbers"])
        app = Apparatus(balls_global=app.balls_global, ranges_z_mm=app.ranges_z_mm,
                        sources_xy_mm=app.sources_xy_mm, axis_direction=app.axis_direction,
                        source_rotation_mrad=app.source_rotation_mrad,
                        source_ids=tuple(d["apparatus"]["source_ids"]))
        spots = {k: tuple(np.nan if x is None else float(x) for x in v)
                 for k, v in d["spots"].items()}
        if any(len(v) != 2 for v in spots.values()):
            raise ValueError("spots: expected [x_um, y_um] for each shot")
        block_xy = np.array(d["block_xy_mm"], float)
        if block_xy.shape != app.sources_xy_mm.shape:
            raise ValueError(f"block_xy_mm has shape {block_xy.shape}, expected "
                             f"{app.sources_xy_mm.shape} (x, y of each source)")
        return cls(plan, spots, None,
                   None if d["magnifications"] is None
                   else Magnifications.from_json(d["magnifications"]),
                   block_xy, float(d["rotation_bias_mrad"]),
                   float(d["rotation_bias_sigma_mrad"]), d["granite_track_mrad"], app,
                   Measurements.from_numbers(np.array(d["measurements_um"], float)),
                   {m: FitResult.from_json(f, where=f"fit {m}") for m, f in d["fits"].items()},
                   None if d.get("spot_noise") is None else SpotNoise.from_json(d["spot_noise"]),
                   None if d.get("apparatus_spec") is None else ApparatusSpec(
                       **d["apparatus_spec"]),
                   None if d.get("verdict") is None else Verdict.from_json(d["verdict"]),
                   dict(d.get("excluded_spots", {})), dict(d.get("refused", {})),
                   str(d.get("threshold", "10 #")))


@dataclass
class CalibrationRun:
    """One calibration with what surrounds it: the seed, the error sources that were on
    (None for a real camera), the truth (empty for a real camera), the accuracy tests
    (virtual bench only) and the time per stage."""

    seed: int
    device_id: str
    calibration: Calibration
    truth: dict
    errors: dict | None = None
    spp: int | None = None
    camera: dict | None = None
    freiburg: dict[str, AccuracyTest] | None = None
    timings_s: dict = field(default_factory=dict)

    def methods_json(self) -> dict:
        """Each method's public result (`fit --json` form, with its covariance, and on
        the virtual bench its constants minus the truth's, all nine)."""
        out = {}
        truth = self.truth.get("camera") if self.truth else None
        for m, f in self.calibration.fits.items():
            out[m] = result_json(f, self.device_id)
            if f.covariance is not None:
                out[m]["covariance"] = f.covariance.tolist()
            if truth:
                out[m]["minus_truth"] = nine.to_json(nine.difference(
                    f.constants(), nine.from_json(truth, where="truth")))
        return out

    def constants_json(self) -> dict:
        """constants.json: the public result of the run."""
        cal = self.calibration
        out = {"seed": self.seed,
               "verdict": None if cal.verdict is None else cal.verdict.to_json()}
        if self.errors is not None:
            out["errors"], out["spp"] = self.errors, self.spp
        if self.camera is not None:
            out["camera"] = self.camera
        out.update({"truth": self.truth, "magnifications": _json_or_none(cal.magnifications),
                    "block_xy_mm": np.asarray(cal.block_xy_mm).tolist(),
                    "rotation_bias_mrad": cal.rotation_bias_mrad,
                    "rotation_bias_sigma_mrad": cal.rotation_bias_sigma_mrad,
                    "threshold": cal.threshold,
                    "excluded_spots": cal.excluded_spots, "refused_methods": cal.refused,
                    "methods": self.methods_json()})
        if self.freiburg is not None:
            out["freiburg"] = {k: v.to_json() for k, v in self.freiburg.items()}
        return out


@dataclass
class Job:
    """The main job: the run, and (virtual bench) its repeat and error budget.

    repeatability: {method: (9,) second calibration minus first}; budget: {row label:
    {setup: {"sagitta_rms_urad", "absolute_rms_urad"}}} of the joint fit. timings_s and
    images_taken: this process's (the run that wrote job.json)."""

    seed: int
    camera_id: str
    bench_name: str
    kind: str
    main: CalibrationRun
    repeatability: dict | None = None
    budget: dict | None = None
    timings_s: dict = field(default_factory=dict)
    images_taken: int | None = None

    def to_json(self) -> dict:
        """job.json: what the report needs beyond the main run's own files, and what
        belongs to the process that wrote it (its timings, the images it took)."""
        return {"seed": self.seed, "camera_id": self.camera_id, "bench_name": self.bench_name,
                "kind": self.kind, "repeatability": self.repeatability, "budget": self.budget,
                "timings_s": self.timings_s, "images_taken": self.images_taken}


def save_run(folder: str, run: CalibrationRun) -> None:
    """calibration.json and constants.json of a run in folder (each atomically)."""
    write_json_atomic(os.path.join(folder, CALIBRATION_FILE),
                      {"device_id": run.device_id, **run.calibration.to_json()})
    write_json_atomic(os.path.join(folder, CONSTANTS_FILE), run.constants_json())


def _read(folder: str, name: str) -> dict:
    path = os.path.join(folder, name)
    try:
        data = load_json(path, finite=True)  # the lab writes no NaN: null
        if not isinstance(data, dict):
            raise ValueError(f"a JSON {type(data).__name__}, expected an object")
        return data
    except FileNotFoundError:
        raise ResultsError(f"{path}: missing: is {folder} a finished calibration "
                           "session?") from None
    except (OSError, ValueError, RecursionError) as e:
        raise ResultsError(f"{path}: unreadable: {e}") from None


def load_run(folder: str) -> CalibrationRun:
    """The run saved in folder by `save_run`; ResultsError naming the file and the field
    that is missing or malformed."""
    c, cal = _read(folder, CONSTANTS_FILE), _read(folder, CALIBRATION_FILE)
    try:
        check_calibration(cal)
        calibration = Calibration.from_json(cal)
        if not calibration.fits:
            raise ValueError("no method's fit (a finished calibration holds at least one)")
        device_id = str(cal["device_id"])
    except _MALFORMED as e:
        raise ResultsError(f"{os.path.join(folder, CALIBRATION_FILE)}: malformed: "
                           f"{_why(e)}") from None
    try:
        check_constants(c)
        fr = c.get("freiburg")
        return CalibrationRun(
            seed=int(c["seed"]), device_id=device_id,
            calibration=calibration, truth=c["truth"], errors=c.get("errors"),
            spp=c.get("spp"), camera=c.get("camera"),
            freiburg=None if fr is None else {k: AccuracyTest.from_json(k, v)
                                              for k, v in fr.items()},
            timings_s=c.get("timings_s", {}))
    except _MALFORMED as e:
        raise ResultsError(f"{os.path.join(folder, CONSTANTS_FILE)}: malformed: "
                           f"{_why(e)}") from None


#: what reading a malformed result file raises (a missing key, a list for a number, ...)
_MALFORMED = (KeyError, TypeError, ValueError, AttributeError, IndexError, StopIteration,
              OverflowError)


def _why(e: Exception) -> str:
    """What an exception of reading a result file says, a missing key as a field."""
    return f"missing field {e}" if isinstance(e, KeyError) else f"{type(e).__name__}: {e}"


def save_job(folder: str, job: Job) -> None:
    """job.json in folder (the main run's files are written by `save_run`)."""
    write_json_atomic(os.path.join(folder, JOB_FILE), job.to_json())


def load_job(folder: str) -> Job:
    """The job saved in folder: job.json and the main run's files."""
    j = _read(folder, JOB_FILE)
    run = load_run(folder)  # its own files named in its own errors
    try:
        timings = j.get("timings_s", {})
        if not isinstance(timings, dict) or not all(
                isinstance(v, (int, float)) for v in timings.values()):
            raise TypeError("timings_s: expected an object of seconds")
        check_job(j)
        return Job(int(j["seed"]), j["camera_id"], j["bench_name"], j["kind"], run,
                   j.get("repeatability"), j.get("budget"), timings, j.get("images_taken"))
    except _MALFORMED as e:
        raise ResultsError(f"{os.path.join(folder, JOB_FILE)}: malformed: {_why(e)}") from None
