"""The commands of a lab's day, behind `lab.cli`'s thin wrappers: `bcam-lab
calibrate-block` (`calibrate_block`) and `bcam-lab calibrate --apparatus FILE`
(`calibrate_with_apparatus`).

Order of calls: each checks its input first (the flags, `--out`, the record, the apparatus
file: bad input is `exits.UsageError`, exit 2, one line naming the file or flag and the
field, before anything is written), opens the camera (the virtual bench's, or
`lab.cameras.open_camera`), then runs `lab.block_job.run_block_job` or
`lab.camera_job.run_data_job`. A fault of the camera or the operator's abort is exit 1,
bad data exit 2, both saying that the images taken are kept (`--resume`).
"""
from __future__ import annotations

import contextlib

from hardware.adapter import OperatorAbort
from hardware.lwdaq import LWDAQError
from virtual_bench.core.bench import Bench
from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.database import APPARATUS, apparatus_from_entry, read_database

from . import inputs
from .apparatus_file import read_apparatus_file
from .block_job import APPARATUS_FILE, run_block_job
from .camera_job import DataOptions, check_type, run_data_job
from .cameras import open_camera, open_positioner
from .exits import Fault, UsageError, print_json, warn
from .outdir import check_out
from .plan import MAX_EXPOSURES
from .progress import ImageProgress
from .records import DeviceRecord
from .results import Job


def _usage(fn, *args, **kw):
    """fn(*args, **kw), a ValueError (a file's or a flag's) as a UsageError."""
    try:
        return fn(*args, **kw)
    except (ValueError, LookupError) as e:
        raise UsageError(str(e)) from None


@contextlib.contextmanager
def _faults(out: str):
    """The camera's faults as exit 1, bad data as exit 2, both saying the images are kept."""
    from scenes.render_backend import RenderBackendError
    from .session import kept_note
    try:
        yield
    except RenderBackendError as e:
        raise UsageError(f"rendering: {e}") from None
    except (LWDAQError, OperatorAbort) as e:
        raise Fault(f"{e}{kept_note(out)}") from None
    except (ValueError, LookupError, RuntimeError) as e:
        raise UsageError(f"{e}{kept_note(out)}") from None


def _camera(a, bench: Bench):
    """(camera or None for the virtual bench's, kind, positioner)."""
    def opened():
        positioner = open_positioner(a.positioner, a.camera)
        if a.camera == "simulated":
            return None, "simulated", positioner
        camera, kind = open_camera(a.camera, bench, seed=a.seed, spp=a.spp)
        return camera, kind, positioner
    return _usage(opened)


def calibrate_with_apparatus(a, bench: Bench, record: DeviceRecord, errors_of) -> Job:
    """`calibrate --apparatus FILE` (`lab.camera_job`); errors_of(a, bench): the CLI's
    --errors parser. The apparatus file is read and checked before anything is written."""
    if a.apparatus is None:
        raise UsageError("--one-source-at-a-time and --exposures: need --apparatus FILE "
                         "(the camera's data alone, with the block calibrated before); the "
                         "whole procedure takes one source at a time already")
    inputs.bounded(a.exposures, "--exposures", 1, MAX_EXPOSURES)
    ids = bench["source_block"]["source_ids"]
    app_file = _usage(read_apparatus_file, a.apparatus, calibration_type=a.calibration_type,
                      source_ids=ids)
    _usage(check_type, record, app_file)
    errors = errors_of(a, bench)  # refuses --errors for a camera not simulated
    errors = errors if a.camera == "simulated" else None
    if a.camera == "simulated":
        _usage(check_type(record, app_file).type_and_code, bench["camera"]["sensor"])
    camera, kind, positioner = _camera(a, bench)
    warn(app_file.warnings)
    with _faults(a.out):
        return run_data_job(camera, kind, bench, out_dir=a.out, seed=a.seed,
                            app_file=app_file, resume=a.resume, positioner=positioner,
                            record=record, errors=errors, spp=a.spp, tracer=a.tracer,
                            source=a.source,
                            options=DataOptions(a.one_source_at_a_time, a.exposures))


def _cmm(a, bench: Bench):
    """The CMM's apparatus of calibrate-block's --apparatus (its latest measurement), the
    bench's nominal one with a warning, or a UsageError (the virtual bench draws its own)."""
    if a.camera == "simulated":
        if a.apparatus is not None:
            raise UsageError("--apparatus: the virtual bench draws its own CMM measurement; "
                             "the option is for cameras other than simulated")
        return None
    if a.apparatus is None:
        warn(["no --apparatus: using the bench's nominal apparatus (balls, ranges, "
               "sources), not a CMM measurement"])
        return bench.apparatus()
    apps = [e for e in _usage(read_database, a.apparatus) if e.title == APPARATUS]
    if not apps:
        raise UsageError(f"{a.apparatus}: no apparatus_measurement entry (the CMM's balls "
                         "and ranges)")
    app = _usage(apparatus_from_entry, apps[-1])
    return Apparatus(balls_global=app.balls_global, ranges_z_mm=app.ranges_z_mm,
                     sources_xy_mm=app.sources_xy_mm, axis_direction=app.axis_direction,
                     source_ids=tuple(bench["source_block"]["source_ids"]))


def calibrate_block(a, bench: Bench, record: DeviceRecord, errors_of) -> int:
    """`bcam-lab calibrate-block` (`lab.block_job`): prints where the apparatus is and
    the block's figures (--json: block.json); exit 3 under --strict when the block
    camera's verdict FAILs."""
    inputs.seed(a.seed)
    _usage(check_out, a.out, "session", resume=a.resume)
    errors = errors_of(a, bench)  # refuses --errors for a camera not simulated
    errors = errors if a.camera == "simulated" else None
    if a.camera == "simulated":
        _usage(record.type_and_code, bench["camera"]["sensor"])
    apparatus = _cmm(a, bench)
    camera, kind, positioner = _camera(a, bench)
    bar = ImageProgress(enabled=not a.json)
    with _faults(a.out):
        try:
            job, block = run_block_job(camera, kind, bench, out_dir=a.out, seed=a.seed,
                                       apparatus_cmm=apparatus, resume=a.resume,
                                       positioner=positioner, record=record, spp=a.spp,
                                       tracer=a.tracer, source=a.source, errors=errors,
                                       progress=bar)
        finally:
            bar.close()
    s = block.summary
    if a.json:
        print_json(s)
    else:
        truth = s.get("truth")
        print(f"block calibrated with {s['block_camera']} ({s['images']} images): rotation "
              f"{s['rotation_mrad']:+.4f} +- {s['rotation_sigma_mrad']:.4f} mrad; sources "
              + ", ".join(f"{i} ({x:.4f}, {y:.4f})" for i, (x, y)
                          in zip(s["source_ids"], s["sources_xy_mm"])) + " mm"
              + (f"; placed minus true {truth['placed_minus_true_rms_um']:.2f} um rms"
                 if truth else ""))
        print(f"the block camera's verdict: {job.main.calibration.verdict.summary()}")
        print(f"apparatus written to {a.out}/{APPARATUS_FILE}"
              + (f" and appended to {record.append_to}" if record.append_to else "")
              + f"; calibrate each camera with --apparatus {a.out}/{APPARATUS_FILE}")
    return 3 if a.strict and not job.main.calibration.verdict.passed else 0
