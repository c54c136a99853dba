"""`bcam-lab`: thin command-line wrappers over the library.

Commands: fit, compare, image, bearing, spots, render, calibrate, calibrate-block, report,
acquire, calibrate-model, reference-sets, regress, sweep, plot, reanalyse. `main` is the one
place where a command ends (`lab.exits`): every error becomes one line on stderr and an exit
code (2 bad input, refused before anything is written; 1 a runtime or hardware fault, or a
`regress` whose set moved; 3 a FAIL verdict under `calibrate --strict`), no traceback;
numpy's warnings are silenced and others are one named line; stdout holds only the result.
Every number of a flag is checked for finiteness and range (`lab.inputs`), and every `--out`
against the folder rules of `lab.outdir` before anything is computed.
Start-up time is the reason for every import inside a command here: the lab (solvers,
scenes, hardware, matplotlib) is imported by the commands that need it, so that `image`
and `bearing` answer fast.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

from solvers import METHODS

from . import help_text, inputs
from .exits import EXIT, Fault, UsageError, guarded, outcome, resume_hint
from .exits import print_json as _print_json
from .exits import warn as _warn
from .fit_command import cmd_compare, cmd_fit
from .flow_arguments import add_block_parser, add_flow_options
from .inputs import integer, real
from .outdir import check_out
from .parallel import one_blas_thread
from .studies.arguments import add_study_parsers, add_sweep_parser
from .version import package_version as _version


class _Help(argparse.RawDescriptionHelpFormatter):
    """Epilogs (`lab.help_text`) as written."""


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kw):
        super().__init__(*args, formatter_class=kw.pop("formatter_class", _Help), **kw)

    def error(self, message):  # one line, exit 2 (argparse prints usage too)
        raise UsageError(f"{self.prog}: {message}")

    def parse_known_args(self, args=None, namespace=None):
        """argparse's, with '--OPTION=--' refused: argparse takes the '--' as the end of
        the options and gives the option an empty list, which no command expects."""
        for arg in (sys.argv[1:] if args is None else args):
            if isinstance(arg, str) and arg.startswith("--") and arg.endswith("=--"):
                raise UsageError(f"{arg}: '--' is not a value of {arg[:-3]}")
        return super().parse_known_args(args, namespace)


def _out(path: str, kind: str, *, resume: bool = False) -> None:
    """--out checked against the folder rules (`lab.outdir`); UsageError otherwise."""
    try:
        check_out(path, kind, resume=resume)
    except ValueError as e:
        raise UsageError(str(e)) from None


def cmd_image(a) -> int:
    cam = inputs.camera_arg(a.camera)
    p = cam.image_of(inputs.numbers([a.x, a.y, a.z], ["X", "Y", "Z"]))
    if not np.all(np.isfinite(p)):
        raise UsageError("the source lies in the pivot's plane: no image")
    if a.json:
        _print_json({"x_um": p[0], "y_um": p[1]})
    else:
        print(f"{p[0]:.4f} {p[1]:.4f}")
    return 0


def cmd_bearing(a) -> int:
    cam = inputs.camera_arg(a.camera)
    origin, d = cam.bearing(inputs.numbers([a.x_um, a.y_um], ["X_UM", "Y_UM"]))
    if not (np.all(np.isfinite(origin)) and np.all(np.isfinite(d))):
        raise UsageError(f"X_UM Y_UM {a.x_um} {a.y_um}: no bearing (the point is too far "
                         "from the sensor for this camera)")
    if a.json:
        _print_json({"pivot_mm": origin.tolist(), "direction": d.tolist()})
    else:
        print(" ".join(f"{v:.6f}" for v in origin) + " " + " ".join(f"{v:.9f}" for v in d))
    return 0


def _record(a):
    """The DeviceRecord of --device-id, --operator, --calibration-type, --sensor-code and
    --append-to, checked before anything is taken."""
    from .records import DeviceRecord
    try:
        return DeviceRecord(a.device_id, a.operator, a.calibration_type,
                            getattr(a, "sensor_code", None), a.append_to).check()
    except ValueError as e:
        raise UsageError(str(e)) from None


def _errors(a, bench):
    """The bench's error model with --errors applied (UsageError naming the term); a
    camera other than the simulated one has no error model to switch."""
    from virtual_bench.core.error_model import ErrorModelError
    model = bench.error_model()
    if a.errors is None:
        return model
    if getattr(a, "camera", "simulated") != "simulated":
        raise UsageError(f"--errors {a.errors}: switches the virtual bench's error model; "
                         f"the camera {a.camera} has its own errors (leave --errors out)")
    try:
        return model.with_switches(a.errors)
    except ErrorModelError as e:
        raise UsageError(f"--errors {a.errors}: {e}") from None


def cmd_calibrate(a) -> int:
    from scenes.render_backend import RenderBackendError

    from .job import job_json, run_job
    bench = _bench(a)
    inputs.seed(a.seed)
    if a.jobs is not None:  # checked on every path, though only the virtual bench's uses them
        inputs.bounded(a.jobs, "--jobs", 1, 256)
    inputs.bounded(a.budget_draws, "--budget-draws", 2, 100000)
    errors = _errors(a, bench)
    record = _record(a)
    _out(a.out, "session", resume=a.resume)
    if a.apparatus is not None or a.one_source_at_a_time or a.exposures != 1:
        from .flow_command import calibrate_with_apparatus  # the camera's data alone
        return _finish_calibrate(a, calibrate_with_apparatus(a, bench, record, _errors), job_json)
    if a.camera != "simulated":
        return _calibrate_camera(a, bench, record)
    try:  # the bench's sensor against the record's type and code, before any render
        record.type_and_code(bench["camera"]["sensor"])
    except ValueError as e:
        raise UsageError(str(e)) from None
    from .progress import ImageProgress
    bar = ImageProgress(enabled=not a.json)
    try:
        job = run_job(bench, out_dir=a.out, seed=a.seed, resume=a.resume, budget=not a.quick,
                      repeat=not a.quick, spp=a.spp, progress=bar,
                      tracer=a.tracer, source=a.source, record=record, errors=errors,
                      budget_draws=a.budget_draws, workers=a.jobs)
    except RenderBackendError as e:
        raise UsageError(f"rendering: {e}") from None
    finally:
        bar.close()
    return _finish_calibrate(a, job, job_json)


def _finish_calibrate(a, job, job_json) -> int:
    """Print the job's JSON or its summary; exit 3 on a FAIL verdict under --strict."""
    verdict = job.main.calibration.verdict
    if a.json:
        _print_json(job_json(job))
    else:
        from .summary import summary_lines
        print("\n".join(summary_lines(job, a.out)))
    return 3 if a.strict and not verdict.passed else 0


def cmd_calibrate_block(a) -> int:
    from .flow_command import calibrate_block
    return calibrate_block(a, _bench(a), _record(a), _errors)


def cmd_report(a) -> int:
    from .outdir import check_out, claim
    from .report import write_report
    from .results import load_job
    check_out(a.session, "report", option="SESSION")
    load_job(a.session)  # a session that cannot be read is refused before its lock is taken
    lock = claim(a.session, "report", option="SESSION")  # no calibrate writes it meanwhile
    try:
        path = write_report(a.session, load_job(a.session))
    finally:
        lock.release()
    if a.json:
        _print_json({"report": path, "html": os.path.join(a.session, "report.html"),
                     "figures": sorted(os.listdir(os.path.join(a.session, "figures")))})
    else:
        print(f"wrote {path} and its figures from the session {a.session}")
    return 0


def _open(a, bench):
    from .cameras import open_camera, open_positioner
    try:
        camera, kind = open_camera(a.camera, bench, seed=a.seed, spp=a.spp)
        return camera, kind, open_positioner(a.positioner, a.camera)
    except (ValueError, LookupError) as e:
        raise UsageError(str(e)) from None


def _calibrate_camera(a, bench, record) -> int:
    """calibrate with a real (LWDAQ) or replayed camera by the whole procedure, with the
    bench's nominal apparatus (with --apparatus: `lab.flow_command`): a fault of the camera
    or the operator's abort is exit 1, bad data exit 2, both saying the images are kept."""
    from hardware.adapter import OperatorAbort
    from hardware.lwdaq import LWDAQError

    from .job import job_json, run_camera_job
    camera, kind, positioner = _open(a, bench)
    _warn(["no --apparatus: the whole procedure with the bench's nominal apparatus, not a "
           "CMM measurement (calibrate-block --apparatus CMM_FILE takes one)"])
    apparatus = bench.apparatus()
    from .session import kept_note
    try:
        job = run_camera_job(camera, kind, bench, out_dir=a.out, seed=a.seed,
                             apparatus=apparatus, resume=a.resume, positioner=positioner,
                             record=record)
    except (LWDAQError, OperatorAbort) as e:
        raise Fault(f"{e}{kept_note(a.out)}") from None
    except (ValueError, LookupError, RuntimeError) as e:
        raise UsageError(f"{e}{kept_note(a.out)}") from None
    return _finish_calibrate(a, job, job_json)


def cmd_acquire(a) -> int:
    from virtual_bench.core.bench import default_bench

    from .measure import THRESHOLD, spot_of
    from .outdir import claim, no_clobber
    from .session import write_image_files
    bench = default_bench()
    inputs.seed(a.seed)
    inputs.spp(a.spp)
    ids = inputs.source_ids(a.sources, bench["source_block"]["source_ids"])
    stem = f"acquired_o{a.orientation:03d}_{a.range}_s{'-'.join(map(str, ids))}"
    _out(a.out, "acquire")
    try:  # an image of this pose there already is never overwritten: refused first
        no_clobber(os.path.join(a.out, stem + ext) for ext in (".daq", ".png", ".json"))
    except ValueError as e:
        raise UsageError(str(e)) from None
    camera, kind, positioner = _open(a, bench)
    if positioner is not None:
        positioner.move_to(orientation_deg=a.orientation, range_name=a.range,
                           stage_mm=(0.0, 0.0))
        positioner.announce(stem)
    img = camera.take_image(shot=stem, orientation_deg=a.orientation, range_name=a.range,
                            source_ids=ids)
    s = spot_of(img, threshold=camera.describe().get("threshold", THRESHOLD))
    s["warnings"] += img.metadata.get("warnings", [])
    _warn(s["warnings"])
    claim(a.out, "acquire")
    write_image_files(img, a.out, stem, overwrite=False, spot=s)
    if a.json:
        _print_json({"image": stem, "folder": a.out, "spot": s})
    else:
        print(f"{stem}: spot {s['x_um']} {s['y_um']}" if s["x_um"] is not None
              else f"{stem}: no spot")
    return 0


def cmd_calibrate_model(a) -> int:
    from .model_calibration import run_model_calibration, summary_text
    inputs.seed(a.seed)
    inputs.bounded(a.spot_sigma_um, "--spot-sigma-um", 0.0, 100.0)
    record = _record(a)
    _out(a.out, "model")
    summary = run_model_calibration(a.out, seed=a.seed, camera_id=a.camera_id,
                                    spot_sigma_um=a.spot_sigma_um, record=record)
    if a.json:
        _print_json(summary)
    else:
        print(summary_text(summary) + f"\nwritten to {a.out}")
    return 0


#: The most spots `spots` reports per image (the field's BCAM analysis asks for a few).
MAX_SPOTS = 1000


def cmd_spots(a) -> int:
    from virtual_bench.core.images import read_image
    from virtual_bench.core.spots import field_line, find_spots, parse_threshold
    try:
        thr = parse_threshold(a.threshold)
    except ValueError as e:
        raise UsageError(f"--threshold: {e}") from None
    inputs.bounded(a.num_spots, "--num-spots", 1, MAX_SPOTS)
    ecc = a.max_ellipse_eccentricity
    if ecc is not None:
        inputs.bounded(ecc, "--max-ellipse-eccentricity", 0.0, 1.0)
    results = []
    for path in a.images:
        img = read_image(path, sensor=a.sensor)
        results.append(find_spots(img, thr, num_spots=a.num_spots,
                                  max_ellipse_eccentricity=ecc))
    if a.json:
        keys = ("x_um", "y_um", "num_pixels", "peak", "accuracy_um", "threshold")
        _print_json([[dict(zip(keys, s.field_values())) for s in r.spots] for r in results])
    else:
        for path, r in zip(a.images, results):
            print(field_line(os.path.basename(path), r, a.num_spots))
    for path, r in zip(a.images, results):
        _warn(f"{path}: {w}" for w in r.warnings)
    return 0


def _bench(a):
    """The --bench file (or the default bench), and --spp checked; UsageError otherwise."""
    from virtual_bench.core.bench import default_bench, load_bench
    bench = load_bench(a.bench) if a.bench is not None else default_bench()
    inputs.spp(a.spp)
    return bench


def cmd_render(a) -> int:
    from scenes.render_backend import RenderBackendError

    from .render_files import render_to_folder
    bench = _bench(a)
    inputs.seed(a.seed)
    ids = inputs.source_ids(a.sources, bench["source_block"]["source_ids"])
    _out(a.out, "render")
    try:
        truth = render_to_folder(bench, orientation_deg=a.orientation, range_name=a.range,
                                 source_ids=ids, spp=a.spp, seed=a.seed, out_dir=a.out,
                                 tracer=a.tracer, source=a.source,
                                 progress=lambda stem: print(f"wrote {os.path.join(a.out, stem)}"
                                                             ".{daq,png,json}", file=sys.stderr))
    except RenderBackendError as e:
        raise UsageError(f"rendering: {e}") from None
    if a.json:
        _print_json(truth["sources"])
    else:
        for sid, t in truth["sources"].items():
            x, y = t["centroid_reference_um"]
            print(f"source {sid}: {t['image']}  true centroid {x:.3f} {y:.3f} um")
    return 0


def cmd_reference_sets(a) -> int:
    from scenes.render_backend import RenderBackendError

    from .reference_sets import DEFAULT_SETS, make_sets
    names = [n.strip() for n in a.sets.split(",")] if a.sets is not None else DEFAULT_SETS
    inputs.seed(a.seed)
    inputs.bounded(a.spread_seeds, "--spread-seeds", 2, 100)
    _out(a.out, "sets")
    try:
        folders = make_sets(a.out, names=names, seed=a.seed, spread_seeds=a.spread_seeds,
                            progress=lambda text: print(f"bcam-lab: {text}", file=sys.stderr))
    except RenderBackendError as e:
        raise UsageError(f"rendering: {e}") from None
    if a.json:
        _print_json({"sets": folders})
    else:
        print("\n".join(f"reference set {n}: {f} (bcam-lab regress {f})"
                        for n, f in folders.items()))
    return 0


def cmd_regress(a) -> int:
    """Exit 0 when nothing moved, 1 when something did; bad input 2, before any output."""
    from scenes.render_backend import RenderBackendError

    from .regress import run_regress, text_report
    from .rerender import render_checks
    try:
        reg = run_regress(a.set, threshold=a.threshold, spots_from=a.spots_from,
                          render_checks=render_checks if a.render else None, junit=a.junit)
    except RenderBackendError as e:
        raise UsageError(f"--render: {e}") from None
    except ValueError as e:  # the set, the spots file, the threshold, the --junit path
        raise UsageError(str(e)) from None
    if a.json:
        _print_json(reg.to_json())
    else:
        print(text_report(reg).rstrip("\n"))
    return 0 if reg.passed else 1


def _sensor_code(text: str) -> int:
    try:
        code = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if abs(code) not in (1, 2):
        raise argparse.ArgumentTypeError(f"{code} is not a sensor code: expected 1, 2 "
                                         "(TC255P, ICX424), negative for rear-facing")
    return code


def _entry_options(p) -> None:
    """How fit and compare choose an entry of a database file, and its sensor."""
    p.add_argument("--device-id", help="one device (default: every device of each file)")
    p.add_argument("--calibration-type", help="the entry's calibration_type")
    p.add_argument("--time", help="the entry's calibration_time, as written (default: the "
                   "latest calibration of the device)")
    p.add_argument("--sensor-code", type=_sensor_code,
                   help="signed sensor code (default: from the calibration type; it must "
                        "agree with a type this lab knows)")


def _record_options(p) -> None:
    """What the database entries of a calibration say (calibrate, calibrate-model)."""
    p.add_argument("--device-id", help="the camera's device_id (default: the camera's id)")
    p.add_argument("--operator", help="operator_name, one word (default: bcam-lab for a "
                   "virtual calibration, the login name for a real one)")
    p.add_argument("--calibration-type", help="calibration_type (default: from the sensor; "
                   "e.g. black_polar_fc, black_polar_rc, icx424_fc)")
    p.add_argument("--append-to", help="also append the entries to this database file "
                   "(created if absent; its other entries are kept as they are)")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="bcam-lab", description="The virtual BCAM calibration lab.")
    p.add_argument("--version", action="version", version=f"bcam-lab {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    f = sub.add_parser("fit", help="fit the constants of database files: every device (or "
                       "--device-id's), one result each")
    f.add_argument("file", nargs="+")
    _entry_options(f)
    f.add_argument("--method", choices=(*METHODS, "field"), default="joint",
                   help="field: the seven-constant fit (D = 0), the field's model")
    f.add_argument("--json", action="store_true")
    f.set_defaults(run=cmd_fit)
    c = sub.add_parser("compare", help="analytic minus global (the note's Table 6), per device")
    c.add_argument("file", nargs="+")
    _entry_options(c)
    c.add_argument("--json", action="store_true")
    c.set_defaults(run=cmd_compare)
    i = sub.add_parser("image", help="image point (um) of a source at mount X Y Z (mm)")
    i.add_argument("camera")
    for n in ("x", "y", "z"):
        i.add_argument(n)
    i.add_argument("--json", action="store_true")
    i.set_defaults(run=cmd_image)
    b = sub.add_parser("bearing", help="bearing line (mount) of an image point (um)")
    b.add_argument("camera")
    b.add_argument("x_um")
    b.add_argument("y_um")
    b.add_argument("--json", action="store_true")
    b.set_defaults(run=cmd_bearing)
    sp = sub.add_parser("spots", help="the spots of BCAM images, as the field measures them",
                        epilog=help_text.SPOTS)
    sp.add_argument("images", nargs="+")
    sp.add_argument("--threshold", default="10 #",
                    help="the field's 't [symbol] [N >|<] [max eccentricity]' (default '10 #')")
    sp.add_argument("--num-spots", type=integer, default=2)
    sp.add_argument("--sensor", choices=("TC255P", "ICX424"),
                    help="the sensor, for an image whose size is not a known sensor's "
                         "(344 x 244 is a TC255P, 700 x 520 an ICX424)")
    sp.add_argument("--max-ellipse-eccentricity", type=real,
                    help="this lab's filter: drop spots whose moment ellipse's "
                         "eccentricity (0..1) is larger")
    sp.add_argument("--json", action="store_true")
    sp.set_defaults(run=cmd_spots)
    r = sub.add_parser("render", help="render spot images of the virtual bench (Mitsuba)")
    r.add_argument("--bench", help="bench description (TOML); default: the note's bench")
    r.add_argument("--orientation", type=integer, choices=(0, 90, 180, 270), required=True)
    r.add_argument("--range", choices=("near", "far"), required=True)
    r.add_argument("--sources", default="5,6,7,8")
    r.add_argument("--spp", type=integer, default=64,
                   help="rays per pixel of each spot's region of interest (default 64)")
    r.add_argument("--seed", type=integer, default=1)
    r.add_argument("--tracer", choices=("mitsuba", "mitsuba-ccd", "reference"), default="mitsuba",
                   help="forward light tracing (default), the backward CCD sensor, or numpy")
    r.add_argument("--source", choices=("model", "uniform"), default="model",
                   help="the LED/opal/hole render (model) or a uniformly lit hole")
    r.add_argument("--out", required=True)
    r.add_argument("--json", action="store_true")
    r.set_defaults(run=cmd_render)
    v = sub.add_parser("calibrate", help="the virtual calibration: the note's procedure on "
                       "rendered images, Freiburg tests, report", epilog=help_text.CALIBRATE)
    v.add_argument("--bench", help="bench description (TOML); default: the note's bench")
    v.add_argument("--out", default="runs/default")
    v.add_argument("--seed", type=integer, default=1)
    v.add_argument("--resume", action="store_true", help="go on with the session in --out")
    v.add_argument("--spp", type=integer, default=16, help="rays per pixel of each spot region")
    v.add_argument("--quick", action="store_true",
                   help="the calibration and its Freiburg tests only (no repeat, no budget)")
    v.add_argument("--errors", help="switch the bench's error terms: a comma list of all, "
                   "none, NAME (on) and -NAME (off), left to right, e.g. all,-cmm or "
                   "none,spot_noise (the names: README, Error model; a list that starts "
                   "with -NAME is given as --errors=-NAME)")
    v.add_argument("--budget-draws", type=integer, default=16,
                   help="draws per error term of the budget (default 16)")
    v.add_argument("--jobs", type=integer,
                   help="the job's Dask workers: renders and budget (default: the cores)")
    v.add_argument("--camera", default="simulated",
                   help="simulated (default), lwdaq://HOST:PORT?driver=IP&... or replay:DIR")
    v.add_argument("--positioner", choices=("manual", "none", "standin"),
                   help="who moves camera and block (default: manual for lwdaq)")
    v.add_argument("--apparatus", help="the apparatus measured before (calibrate-block's "
                   "apparatus.txt): only the camera's data is taken, 8 images")
    v.add_argument("--tracer", choices=("mitsuba", "mitsuba-ccd", "reference"), default="mitsuba")
    v.add_argument("--source", choices=("model", "uniform"), default="model")
    _record_options(v)
    v.add_argument("--sensor-code", type=_sensor_code,
                   help="signed sensor code (default: from --calibration-type, else the "
                        "images' sensor, front-facing)")
    v.add_argument("--json", action="store_true")
    v.add_argument("--strict", action="store_true",
                   help="exit with code 3 when the verdict FAILs (default: report it, exit 0)")
    add_flow_options(v)
    v.set_defaults(run=cmd_calibrate)
    add_block_parser(sub, cmd_calibrate_block, _record_options, _sensor_code)
    rp = sub.add_parser("report", help="redraw report.md and its figures from a session")
    rp.add_argument("session", help="a session folder written by bcam-lab calibrate")
    rp.add_argument("--json", action="store_true", help="what it wrote, as JSON")
    rp.set_defaults(run=cmd_report)
    q = sub.add_parser("acquire", help="take one image with a camera")
    q.add_argument("--camera", default="simulated")
    q.add_argument("--positioner", choices=("manual", "none", "standin"))
    q.add_argument("--orientation", type=integer, choices=(0, 90, 180, 270), default=0)
    q.add_argument("--range", choices=("near", "far"), default="near")
    q.add_argument("--sources", default="5")
    q.add_argument("--seed", type=integer, default=1)
    q.add_argument("--spp", type=integer, default=16)
    q.add_argument("--out", required=True)
    q.add_argument("--json", action="store_true", help="the image's name and spot as JSON")
    q.set_defaults(run=cmd_acquire)
    k = sub.add_parser("calibrate-model", help="a calibration from model spots (no rendering)")
    k.add_argument("--out", default="runs/model")
    k.add_argument("--seed", type=integer, default=1)
    k.add_argument("--camera-id", default="41", help="a camera of the note's Table 5")
    k.add_argument("--spot-sigma-um", type=real, default=0.3)
    _record_options(k)
    k.add_argument("--json", action="store_true")
    k.set_defaults(run=cmd_calibrate_model)
    _regress_parsers(sub)
    add_sweep_parser(sub, cmd_sweep)
    add_study_parsers(sub)
    return p


def _regress_parsers(sub) -> None:
    """reference-sets and regress (the sets' names are checked by lab.reference_sets)."""
    rs = sub.add_parser("reference-sets", help="render reference sets for regression tests")
    rs.add_argument("--out", required=True, help="folder to hold one folder per set")
    rs.add_argument("--sets", help="comma-separated names (default: all but renders)")
    rs.add_argument("--seed", type=integer, default=1)
    rs.add_argument("--spread-seeds", type=integer, default=4,
                    help="image seeds for the spread (2 to 100)")
    rs.add_argument("--json", action="store_true", help="{set name: folder} as JSON")
    rs.set_defaults(run=cmd_reference_sets)
    g = sub.add_parser("regress", help="a reference set analysed again and refitted; exit 1 "
                       "when a spot or a constant moved beyond its tolerance")
    g.add_argument("set", help="a reference set's folder (bcam-lab reference-sets)")
    g.add_argument("--spots-from", help="another program's spots, the field's line per image")
    g.add_argument("--threshold", help="the analysis threshold (default: the set's)")
    g.add_argument("--render", action="store_true", help="render every image again, compare")
    g.add_argument("--junit", help="write a JUnit XML report to this file")
    g.add_argument("--json", action="store_true")
    g.set_defaults(run=cmd_regress)


def cmd_sweep(a) -> int:
    from .studies.command import cmd_sweep as run  # deferred: pandas, dask
    return run(a)


def main(argv: list[str] | None = None) -> int:
    """Run one command; its exit code (`lab.exits`). Every error is one line on stderr;
    BCAM_LAB_DEBUG=1 lets an internal error (a bug) show its traceback."""
    with guarded():
        try:
            args = build_parser().parse_args(argv)
            with one_blas_thread():  # small matrices: a second BLAS thread only waits
                return args.run(args)
        except BaseException as e:  # the one place where a command ends (module docstring)
            code, line = outcome(e)
            line = resume_hint(line, argv) if code == EXIT["interrupted"] else line
            if os.environ.get("BCAM_LAB_DEBUG") and line and line.startswith("internal error"):
                raise
            if line:
                sys.stdout.flush()
                print(f"bcam-lab: error: {line}", file=sys.stderr)
            return code


if __name__ == "__main__":
    sys.exit(main())
