"""Reference sets: rendered calibrations (or a few renders) kept with their truth and the
results expected of them, for regression tests of the analysis and the solvers
(`lab.regress`, `bcam-lab regress`).

Order of calls: `make_sets(out_dir, names=DEFAULT_SETS, seed=1, spread_seeds=4)` ->
{name: folder}, each made by `make_set(SETS[name], folder, ...)`:
1. the set's images. A "calibration" set is a complete session of the note's procedure
   (`lab.calibration.run_calibration` without the Freiburg tests): images/ with each image
   as .daq, 16-bit PNG and sidecar, session.json, calibration.json, constants.json with the
   truth, and bench.json and calibration.txt (the field's database file). An "images" set
   is a few single renders (images/ and their sidecars).
2. the seed-to-seed spread: the same apparatus imaged again with `spread_seeds` further
   image seeds (a calibration set's runs go to a temporary folder, removed after): the
   standard deviation of each spot and of each method's constants over them and the set's
   own images;
3. each image's true light centroid, by the float64 tracer (`scenes.reference`);
4. reference.json (`REFERENCE_FILE`): for every image its files' SHA-256, the expected spot
   (the field's six numbers), its spread (a calibration set's pooled over the images of
   its range), tolerance (TOLERANCE_SIGMAS x spread) and truth;
   for every method the nine constants with the same, and the truth's; the settings; the
   stamp of the machine and software that rendered it (`lab.stamp`).
`load_reference(folder)` reads reference.json back, checked. The set's images are never
written again after step 1; nothing here compares anything (`lab.regress` does).
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from virtual_bench.core import constants as nine
from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.atomic import write_json_atomic
from virtual_bench.core.bench import Bench, default_bench
from virtual_bench.core.images import read_image
from virtual_bench.core.placements import Placements
from virtual_bench.core.reading import load_json
from virtual_bench.core.sensors import SENSORS
from virtual_bench.core.thresholds import parse_threshold

from scenes.rays import source_rays
from scenes.reference import centroid_um, trace_reference
from scenes.render import BenchRenderer

from .calibration import run_calibration
from .measure import THRESHOLD, spot_of
from .records import DeviceRecord, database_text, write_database
from .session import Session, write_image_files
from .stamp import render_stamp

REFERENCE_FILE = "reference.json"
FORMAT = "bcam-lab reference set 1"
#: A quantity's tolerance against its expectation, in its seed-to-seed spreads: a change
#: of the analysis that moves a spot or a constant by a tenth of its noise is named (a
#: bias that size is what about a hundred calibrations would show at one sigma).
TOLERANCE_SIGMAS = 0.1
#: The smallest tolerance (a quantity that does not scatter, e.g. the field fit's D = 0):
#: in um for spots, in the constant's unit for constants.
TOLERANCE_FLOOR = 1e-9
#: Rays of the float64 tracer per image for its true light centroid (~0.005 um of noise:
#: `benchmarks/reproducibility.py`).
TRUTH_RAYS = 2 ** 16
KINDS = ("calibration", "images")


class ReferenceError(ValueError):
    """A reference set that cannot be read; the message names the file and the field."""


def _ideal() -> Bench:
    return default_bench().with_ideal_optics()


def _figured() -> Bench:
    # astigmatism (D ~ 5e-3) and coma (the axis turned, ~0.4 um of model error)
    return default_bench().with_values(camera__mirror1__zernike_waves={"Z5": 0.25, "Z7": 0.3})


def _icx424() -> Bench:
    return default_bench().with_values(camera__sensor="ICX424", camera__id="VBCAM2")


def _saturated() -> Bench:
    # 3 times the full well in the brightest pixel (flat tops, clipped at 255), and the
    # image moved up so that the spots of the sources at the top pass close to the bounds
    return default_bench().with_values(exposure__peak_electrons=450000.0,
                                       camera__fold__ccd_shift_mm=[0.05, 0.05])


def _faint() -> Bench:
    # 10 counts above the dark level in the brightest pixel: the 8-bit steps and the read
    # noise rule the centroid
    return default_bench().with_values(exposure__peak_electrons=10000.0)


@dataclass(frozen=True)
class SetSpec:
    """One reference set: what it is for, its bench and its render settings.

    kind "calibration": the note's whole procedure (bench(), spp); kind "images": the
    renders listed in images, each (stem, bench name in BENCHES, orientation deg, range,
    source id), with n_rays rays each."""

    name: str
    description: str
    kind: str
    bench: Callable[[], Bench] = default_bench
    spp: int = 4
    tracer: str = "mitsuba"
    source: str = "model"
    images: tuple = ()
    n_rays: int | None = None
    spread_seeds: int | None = None  # default: make_set's


BENCHES: dict[str, Callable[[], Bench]] = {"ideal": _ideal, "default": default_bench}

SETS: dict[str, SetSpec] = {s.name: s for s in (
    SetSpec("ideal", "ideal optics (thin lens, no filter, flat mirrors): exact constants",
            "calibration", _ideal),
    SetSpec("default", "the default bench (the note's camera, a cylindrical mirror)",
            "calibration", default_bench),
    SetSpec("figured", "mirror 1 figured by 0.25 wave of astigmatism (Z5) and 0.3 of coma "
            "(Z7): a large D and a map the model cannot hold", "calibration", _figured),
    SetSpec("icx424", "an ICX424 camera (700 x 520 pixels of 7.4 um)", "calibration", _icx424),
    SetSpec("saturated", "hard case: flat-topped saturated spots (3 full wells), spots close "
            "to the analysis bounds", "calibration", _saturated),
    SetSpec("faint", "hard case: faint spots, 10 counts above the dark level",
            "calibration", _faint),
    SetSpec("renders", "two single renders, the lab's own regression test (tests/data)",
            "images", source="uniform", n_rays=2 ** 14, spread_seeds=8,
            images=(("ideal_o000_near_s5", "ideal", 0, "near", 5),
                    ("default_o090_far_s7", "default", 90, "far", 7))),
)}
#: What `bcam-lab reference-sets` makes unless told otherwise.
DEFAULT_SETS = ("ideal", "default", "figured", "icx424", "saturated", "faint")


def check_names(names) -> list[str]:
    """names, checked against SETS; ValueError listing the valid ones."""
    names = list(names)
    bad = [n for n in names if n not in SETS]
    if bad or not names:
        raise ValueError(f"reference set {', '.join(bad) or '(none)'}: expected names among "
                         f"{', '.join(SETS)}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"reference set {', '.join(twice)}: named twice (each set is made "
                         "once, into its own folder)")
    return names


def make_sets(out_dir: str, *, names=DEFAULT_SETS, seed: int = 1, spread_seeds: int = 4,
              progress: Callable[[str], None] | None = None) -> dict[str, str]:
    """Each named set in out_dir/NAME (module docstring); {name: folder}. A folder that
    exists already is refused before anything is rendered (ValueError)."""
    names = check_names(names)
    if spread_seeds < 2:
        raise ValueError(f"spread_seeds must be >= 2 (a spread needs them), got {spread_seeds}")
    folders = {n: os.path.join(out_dir, n) for n in names}
    taken = [f for f in folders.values() if os.path.lexists(f)]  # a broken link too
    if taken:
        raise ValueError(f"{taken[0]}: exists already; choose another --out or remove it")
    for n, folder in folders.items():
        make_set(SETS[n], folder, seed=seed, spread_seeds=spread_seeds, progress=progress)
    return folders


def make_set(spec: SetSpec, folder: str, *, seed: int = 1, spread_seeds: int = 4,
             progress: Callable[[str], None] | None = None) -> dict:
    """One reference set in folder (module docstring); returns its reference.json."""
    say = progress or (lambda text: None)
    t0 = time.perf_counter()
    k = spec.spread_seeds or spread_seeds
    seeds = [seed + 1000 * (i + 1) for i in range(k)]
    if spec.kind == "calibration":
        ref = _calibration_set(spec, folder, seed, seeds, say)
    else:
        ref = _images_set(spec, folder, seed, seeds, say)
    ref.update(format=FORMAT, name=spec.name, description=spec.description, kind=spec.kind,
               made_unix_s=int(time.time()), made_in_s=round(time.perf_counter() - t0, 1))
    ref["settings"].update(seed=seed, spread_seeds=seeds, tolerance_sigmas=TOLERANCE_SIGMAS,
                           tracer=spec.tracer, source=spec.source, truth_rays=TRUTH_RAYS)
    write_json_atomic(os.path.join(folder, REFERENCE_FILE), ref)
    say(f"set {spec.name}: written to {folder} in {ref['made_in_s']:.0f} s")
    return ref


def _calibration_set(spec: SetSpec, folder: str, seed: int, seeds: list[int], say) -> dict:
    """Steps 1-3 for a calibration set: the session, its spread, the images' truth."""
    bench = spec.bench().with_values(name=f"reference-{spec.name}")
    kw = {"seed": seed, "spp": spec.spp, "tracer": spec.tracer, "source": spec.source,
          "freiburg": False}
    say(f"set {spec.name}: the calibration (seed {seed})")
    run = run_calibration(bench, out_dir=folder, **kw)
    _database_files(folder, bench, seed, run)
    spots = [run.calibration.spots]
    consts = [_constants(run.calibration.fits)]
    scratch = tempfile.mkdtemp(prefix=f"bcam-lab-spread-{spec.name}-")
    try:
        for i, s in enumerate(seeds):
            say(f"set {spec.name}: spread, image seed {s} ({i + 1} of {len(seeds)})")
            again = run_calibration(bench, out_dir=os.path.join(scratch, str(s)),
                                    image_seed=s, **kw)
            spots.append(again.calibration.spots)
            consts.append(_constants(again.calibration.fits))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    say(f"set {spec.name}: the true light centroids")
    renderer = _truth_renderer(bench, spec.source, run.truth)
    scale = 1.0 + run.truth["stage_scale_error"]
    images = {}
    for shot in run.calibration.plan:
        with open(os.path.join(folder, "images", shot.name + ".json"), encoding="utf-8") as f:
            side = json.load(f)
        hole = renderer.hole(shot.orientation_deg, shot.range_name, shot.source_id,
                             shift_global_mm=(*(np.array(shot.stage_mm) * scale), 0.0))
        images[shot.name] = _image_entry(folder, shot.name, side, [s[shot.name] for s in spots],
                                         _true_centroid(renderer, hole, side["seed"]))
    _pool_by_range(images, {s.name: s.range_name for s in run.calibration.plan})
    joint = run.calibration.fits["joint"]
    return {"settings": {"threshold": run.calibration.threshold, "spp": spec.spp},
            "stamp": render_stamp(variant=_variant(folder, run.calibration.plan[0].name),
                                  tracer=spec.tracer),
            "fit": {"sensor_code": int(joint.camera.sensor_code),
                    "refused": dict(run.calibration.refused),
                    "excluded_spots": dict(run.calibration.excluded_spots),
                    "rejected": {m: list(f.rejected_spots)
                                 for m, f in run.calibration.fits.items()}},
            "images": images,
            "constants": _constant_entries(consts, run.truth["camera"],
                                           {m: f.sigma for m, f in run.calibration.fits.items()})}


def _database_files(folder: str, bench: Bench, seed: int, run) -> None:
    """bench.json and calibration.txt (the field's database file) of the set's session."""
    write_json_atomic(os.path.join(folder, "bench.json"), {"seed": seed, "bench": bench.to_dict()})
    resolved = DeviceRecord().resolve(bench["camera"]["sensor"],
                                      default_id=bench["camera"]["id"],
                                      default_operator="bcam-lab")
    text = database_text(run.calibration, resolved, time_s=Session(folder).started_unix_s(),
                         provenance=f"bcam-lab reference set {bench['name']}, seed {seed}")
    write_database(folder, text, None)


def _variant(folder: str, name: str) -> str:
    """The Mitsuba variant (or numpy-float64) recorded in an image's sidecar."""
    with open(os.path.join(folder, "images", name + ".json")) as f:
        return json.load(f).get("variant", "unknown")


def placements_of(truth: dict) -> Placements:
    """The set-up's placements a calibration's truth recorded (`core.placements`): where
    the camera, the roll cage and the block truly were for each image set."""
    p = truth["placements"]
    return Placements(np.array(p["seating"], float), np.array(p["cage"], float),
                      np.array(p["block"], float))


def apparatus_of(numbers, bench: Bench) -> Apparatus:
    """An Apparatus from the field's 48 numbers with the bench's source ids."""
    app = Apparatus.from_numbers(numbers)
    return Apparatus(balls_global=app.balls_global, ranges_z_mm=app.ranges_z_mm,
                     sources_xy_mm=app.sources_xy_mm, axis_direction=app.axis_direction,
                     source_rotation_mrad=app.source_rotation_mrad,
                     source_ids=tuple(bench["source_block"]["source_ids"]))


def _truth_renderer(bench: Bench, source: str, truth: dict) -> BenchRenderer:
    """The float64 tracer of the set's bench, with the set-up where it truly was."""
    return BenchRenderer(bench, tracer="reference", source=source,
                         placements=placements_of(truth), diffraction=False)


def _true_centroid(renderer: BenchRenderer, hole, seed: int) -> list[float]:
    """The light's centroid (2,) um of a hole by the float64 tracer, TRUTH_RAYS rays."""
    rays = source_rays(renderer.optics, hole, renderer.radiance, n_rays=TRUTH_RAYS, seed=seed)
    return centroid_um(trace_reference(renderer.optics, rays)).tolist()


def _constants(fits: dict) -> dict[str, np.ndarray]:
    """{method: (9,) constants} of a calibration's fits."""
    return {m: f.constants() for m, f in fits.items()}


def _spread(samples: np.ndarray) -> np.ndarray:
    """(n, k) samples -> (k,) their standard deviation (ddof 1) over the finite ones (NaN
    where fewer than two are)."""
    out = np.full(samples.shape[1], np.nan)
    for j in range(samples.shape[1]):
        v = samples[np.isfinite(samples[:, j]), j]
        if v.size >= 2:
            out[j] = np.std(v, ddof=1)
    return out


def _tolerance(spread) -> list[float]:
    """TOLERANCE_SIGMAS x spread, at least TOLERANCE_FLOOR (a NaN spread: the floor)."""
    s = np.nan_to_num(np.asarray(spread, float), nan=0.0)
    return np.maximum(TOLERANCE_SIGMAS * s, TOLERANCE_FLOOR).tolist()


def _image_entry(folder: str, name: str, side: dict, samples: list, truth_um) -> dict:
    """reference.json's entry of one image: files, expected spot, spread, tolerance, truth.
    samples: (x_um, y_um) of the image's spot, the set's own first."""
    path = os.path.join(folder, "images", _analysed_file(side))
    img = read_image(path, pitch_um=side.get("pitch_um"))
    spot = spot_of(img, threshold=side.get("spot", {}).get("threshold_text", THRESHOLD))
    spread = _spread(np.array(samples, float))
    keys = ("x_um", "y_um", "num_pixels", "peak", "accuracy_um", "threshold", "touches_bounds")
    return {"file": "images/" + _analysed_file(side), "sha256": side["sha256"],
            "spot": {k: spot.get(k) for k in keys}, "spread_um": spread.tolist(),
            "tolerance_um": _tolerance(spread), "truth_um": list(truth_um)}


def _pool_by_range(images: dict, ranges: dict[str, str]) -> None:
    """Each image's spread (and tolerance) replaced by the pooled spread of the images of
    its range, x and y apart (the root mean square of their own): one image's own, from
    spread_seeds + 1 samples, is uncertain by ~35 %, the pooled one by a few per cent. Its
    own stays in "own_spread_um"."""
    for r in set(ranges.values()):
        own = np.array([images[n]["spread_um"] for n in images if ranges[n] == r], float)
        pooled = np.sqrt(np.nanmean(own ** 2, axis=0))
        for n in images:
            if ranges[n] == r:
                images[n]["own_spread_um"] = images[n]["spread_um"]
                images[n]["spread_um"] = pooled.tolist()
                images[n]["tolerance_um"] = _tolerance(pooled)


def _analysed_file(side: dict) -> str:
    """The file the analysis reads: the .daq where the image has one, else the PNG (as
    `lab.session` loads it)."""
    files = side.get("files", [])
    return next((f for f in files if f.endswith(".daq")), files[-1] if files else "")


def _constant_entries(samples: list[dict], truth_json: dict, stated: dict) -> dict:
    """{method: {constant name: {expected, spread, tolerance, truth, stated_sigma, unit}}};
    samples: [{method: (9,)}], the set's own first; stated: {method: (9,) the sigma the
    method states (spot noise and the apparatus's errors)}. D's sign is taken nearer the
    set's own."""
    truth = nine.from_json(truth_json, where="truth")
    out = {}
    for m, first in samples[0].items():
        rows = [first + nine.difference(s[m], first) for s in samples if m in s]
        spread = _spread(np.array(rows))
        tol = _tolerance(spread)
        t = first - nine.difference(first, truth)
        out[m] = {c.name: {"expected": float(first[i]), "spread": float(np.nan_to_num(spread[i])),
                           "tolerance": tol[i], "truth": float(t[i]),
                           "stated_sigma": float(np.nan_to_num(stated[m][i])), "unit": c.unit}
                  for i, c in enumerate(nine.CONSTANTS)}
    return out


def _images_set(spec: SetSpec, folder: str, seed: int, seeds: list[int], say) -> dict:
    """Steps 1-3 for an images set: each render (seed), its spread over seeds, its truth."""
    images_dir = os.path.join(folder, "images")
    os.makedirs(images_dir)
    images, variant = {}, "unknown"
    for stem, bench_name, o, r, sid in spec.images:
        bench = BENCHES[bench_name]()
        say(f"set {spec.name}: {stem}")
        R = BenchRenderer(bench, tracer=spec.tracer, source=spec.source)
        variant = R.variant
        img, _ = R.image(o, r, [sid], n_rays=spec.n_rays, seed=seed)
        spot = spot_of(img)
        write_image_files(img, images_dir, stem, spot=spot)
        samples = [(spot["x_um"], spot["y_um"])]
        for s in seeds:
            again = spot_of(R.image(o, r, [sid], n_rays=spec.n_rays, seed=s)[0])
            samples.append((again["x_um"], again["y_um"]))
        with open(os.path.join(images_dir, stem + ".json")) as f:
            side = json.load(f)
        truth = BenchRenderer(bench, tracer="reference", source=spec.source, diffraction=False)
        images[stem] = _image_entry(folder, stem, side, samples,
                                    _true_centroid(truth, truth.hole(o, r, sid), seed))
    return {"settings": {"threshold": THRESHOLD, "n_rays": spec.n_rays},
            "stamp": render_stamp(variant=variant, tracer=spec.tracer), "images": images}


@dataclass
class Reference:
    """A reference set as read back: its folder, reference.json (`data`) and, for a
    calibration set, the session's header (session.json) and result files' content."""

    folder: str
    data: dict
    session: dict = field(default_factory=dict)
    calibration: dict = field(default_factory=dict)
    constants: dict = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return self.data["kind"]

    @property
    def images(self) -> dict:
        return self.data["images"]


def _read_json(path: str, what: str) -> dict:
    try:
        d = load_json(path)
    except FileNotFoundError:
        raise ReferenceError(f"{path}: missing: is {os.path.dirname(path) or '.'} a reference "
                             f"set ({what})?") from None
    except (OSError, ValueError, RecursionError) as e:  # RecursionError: [[[[... 5000 deep
        raise ReferenceError(f"{path}: unreadable: {str(e)[:200]}") from None
    if not isinstance(d, dict):
        raise ReferenceError(f"{path}: expected a JSON object, got {type(d).__name__}")
    return d


#: The largest magnitude of a number in reference.json (um, mm, mrad: a metre of a spot's
#: move is nonsense, and its printed rounding must not overflow).
NUMBER_LIMIT = 1e6


def _finite(x, low: float = -NUMBER_LIMIT) -> bool:
    """x is a JSON number (not a bool), finite, at least low and at most NUMBER_LIMIT."""
    if not isinstance(x, (int, float)) or isinstance(x, bool):
        return False
    try:
        return bool(np.isfinite(float(x)) and low <= float(x) <= NUMBER_LIMIT)
    except OverflowError:  # an integer beyond any float
        return False


def _numbers(path: str, where: str, value, n: int, *, low: float = -NUMBER_LIMIT,
             nulls: bool = False) -> None:
    """ReferenceError unless value is a list of n finite numbers from low to NUMBER_LIMIT
    (or nulls)."""
    if not (isinstance(value, list) and len(value) == n and all(
            (x is None and nulls) or _finite(x, low) for x in value)):
        what = f"{n} numbers (finite, " + (f"from 0 to {NUMBER_LIMIT:g}" if low == 0 else
                                           f"within +-{NUMBER_LIMIT:g}") + \
            (", or null)" if nulls else ")")
        raise ReferenceError(f"{path}: field {where} is {repr(value)[:80]}, expected {what}")


def _image_entry_check(path: str, where: str, e) -> None:
    """One entry of images: its file inside the set, its files' SHA-256, its spot (x_um and
    y_um numbers, or nulls for none), tolerance (>= 0), truth and spread."""
    if not isinstance(e, dict) or not isinstance(e.get("file"), str) or \
            not isinstance(e.get("sha256"), dict) or not isinstance(e.get("spot"), dict):
        raise ReferenceError(f"{path}: field {where}: expected file, sha256 and spot")
    f = e["file"]
    if not f or "\0" in f or os.path.isabs(f) or ".." in os.path.normpath(f).split(os.sep):
        raise ReferenceError(f"{path}: field {where}.file is {f[:80]!r}, expected a path "
                             "inside the set's folder")
    for name, digest in e["sha256"].items():
        if not name or name in (".", "..") or "/" in name or "\0" in name or \
                not (isinstance(digest, str) and len(digest) == 64
                     and all(c in "0123456789abcdef" for c in digest)):
            raise ReferenceError(f"{path}: field {where}.sha256: expected file names of "
                                 "images/ and their SHA-256 (64 hex digits)")
    _numbers(path, f"{where}.spot", [e["spot"].get("x_um"), e["spot"].get("y_um")], 2,
             nulls=True)
    if e["spot"].get("touches_bounds") not in (None, True, False):
        raise ReferenceError(f"{path}: field {where}.spot.touches_bounds: expected true, "
                             "false or null")
    _numbers(path, f"{where}.tolerance_um", e.get("tolerance_um"), 2, low=0.0)
    _numbers(path, f"{where}.truth_um", e.get("truth_um"), 2)
    if "spread_um" in e:
        _numbers(path, f"{where}.spread_um", e["spread_um"], 2, low=0.0, nulls=True)


def _constants_check(path: str, d: dict) -> None:
    """A calibration set's expected constants and its fit's settings."""
    if not isinstance(d.get("constants"), dict) or not isinstance(d.get("fit"), dict):
        raise ReferenceError(f"{path}: fields constants and fit: expected objects")
    for m, cs in d["constants"].items():
        for c in nine.NAMES:
            e = cs.get(c) if isinstance(cs, dict) else None
            e = e if isinstance(e, dict) else {}
            _numbers(path, f"constants.{m}.{c}", [e.get("expected"), e.get("truth")], 2)
            _numbers(path, f"constants.{m}.{c}", [e.get("tolerance"), e.get("spread", 0.0),
                                                  e.get("stated_sigma", 0.0)], 3, low=0.0,
                     nulls=True)
            if e.get("tolerance") is None:
                raise ReferenceError(f"{path}: field constants.{m}.{c}.tolerance: missing")
    fit = d["fit"]
    code = fit.get("sensor_code")
    if not (isinstance(code, int) and not isinstance(code, bool) and abs(code) in SENSORS):
        valid = ", ".join(f"+-{c} ({s.name})" for c, s in SENSORS.items())
        raise ReferenceError(f"{path}: field fit.sensor_code is {code!r}, expected a sensor "
                             f"code: {valid}")  # the set's, not a refit's failure (MOVED)
    if not isinstance(fit.get("refused", {}), dict) or not isinstance(
            fit.get("rejected", {}), dict) or not all(
            isinstance(v, list) for v in fit.get("rejected", {}).values()):
        raise ReferenceError(f"{path}: fields fit.refused and fit.rejected: expected objects "
                             "(rejected: a list per method)")


def _check(path: str, d: dict) -> None:
    """ReferenceError naming the field of reference.json that is missing or malformed."""
    if d.get("format") != FORMAT:
        raise ReferenceError(f"{path}: field format is {d.get('format')!r}, expected {FORMAT!r}")
    if d.get("kind") not in KINDS:
        raise ReferenceError(f"{path}: field kind is {d.get('kind')!r}, expected one of "
                             f"{', '.join(KINDS)}")
    for key in ("settings", "stamp", "images"):
        if not isinstance(d.get(key), dict):
            raise ReferenceError(f"{path}: field {key} is missing or not an object")
    if not isinstance(d["settings"].get("threshold"), str):
        raise ReferenceError(f"{path}: field settings.threshold: expected a threshold string")
    try:
        parse_threshold(d["settings"]["threshold"])
    except ValueError as e:
        raise ReferenceError(f"{path}: field settings.threshold: {e}") from None
    if not isinstance(d.get("name"), str):
        raise ReferenceError(f"{path}: field name: expected the set's name")
    for name, e in d["images"].items():
        _image_entry_check(path, f"images.{name}", e)
    if d["kind"] == "calibration":
        _constants_check(path, d)


def load_reference(folder: str) -> Reference:
    """The reference set in folder, checked (ReferenceError naming the file and field);
    a calibration set's session header and result files are read too."""
    if not os.path.isdir(folder):
        raise ReferenceError(f"{folder}: not a folder: expected a reference set "
                             "(bcam-lab reference-sets --out DIR)")
    path = os.path.join(folder, REFERENCE_FILE)
    data = _read_json(path, "its reference.json")
    _check(path, data)
    ref = Reference(folder, data)
    if ref.kind == "calibration":
        ref.session = _read_json(os.path.join(folder, "session.json"), "its session header")
        ref.calibration = _read_json(os.path.join(folder, "calibration.json"), "its spots")
        ref.constants = _read_json(os.path.join(folder, "constants.json"), "its truth")
    return ref
