"""The arguments of `bcam-lab sweep` (argparse only, so that the CLI starts fast).

Order of calls: `lab.cli.build_parser` calls `add_sweep_parser(subparsers, cmd_sweep)`;
`studies.command.spec_from_args` reads what it parsed.
"""
from __future__ import annotations

from ..inputs import integer


def add_sweep_parser(sub, run) -> None:
    """The `sweep` subcommand's arguments on the CLI's subparsers; run: its command."""
    w = sub.add_parser("sweep", help="calibrations over bench fields x seeds, analysed "
                       "several ways: one table, its summary and figures")
    w.add_argument("--bench", help="base bench description (TOML); default: the note's bench")
    w.add_argument("--set", action="append", metavar="FIELD=V1,V2,...",
                   help="a swept bench field by its dotted path and its values (TOML "
                        "syntax), e.g. camera.mirror1.sag_cylindrical_waves=0,1,2; repeatable")
    mode = w.add_mutually_exclusive_group()
    mode.add_argument("--grid", action="store_true",
                      help="every combination of the --set values (default)")
    mode.add_argument("--zip", action="store_true",
                      help="the i-th value of every --set together")
    w.add_argument("--seeds", default="1", help="seeds, e.g. 1-8 or 1,3,5 (default 1)")
    w.add_argument("--errors", help="switch the bench's error terms, as calibrate --errors")
    w.add_argument("--analyses", default="field,light,model",
                   help="field (threshold centroids), light (light centroids), model "
                        "(noise-free nine-constant spots, true apparatus); default all")
    w.add_argument("--out", required=True, help="the sweep's folder (new, empty, or this "
                   "same sweep's to resume it)")
    where = w.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=integer,
                       help="local Dask workers, 1 to 256 (default: the cores)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="a Dask scheduler, e.g. tcp://host:8786")
    w.add_argument("--spp", type=integer, default=16,
                   help="rays per pixel of each spot region (1 to 4096)")
    w.add_argument("--tracer", choices=("mitsuba", "mitsuba-ccd", "reference"),
                   default="mitsuba")
    w.add_argument("--source", choices=("model", "uniform"), default="model")
    w.add_argument("--no-diffraction", action="store_true",
                   help="leave the exit pupil's diffraction out of the images (cheaper)")
    w.add_argument("--no-freiburg", action="store_true", help="skip Freiburg's tests")
    w.add_argument("--json", action="store_true", help="what it did and wrote, as JSON")
    w.set_defaults(run=run)


def _deferred(name: str):
    """The command `studies.command.<name>`, imported when it runs (pandas, dask)."""
    def run(a) -> int:
        from . import command
        return getattr(command, name)(a)
    return run


def add_study_parsers(sub) -> None:
    """`plot SWEEP` and `reanalyse SESSION` on the CLI's subparsers."""
    plot, reanalyse = _deferred("cmd_plot"), _deferred("cmd_reanalyse")
    p = sub.add_parser("plot", help="a sweep's table, summary and figures drawn again from "
                       "its folder (nothing rendered or fitted)")
    p.add_argument("sweep", help="a sweep's folder (bcam-lab sweep --out)")
    p.add_argument("--json", action="store_true", help="the files written, as JSON")
    p.set_defaults(run=plot)
    r = sub.add_parser("reanalyse", help="one session's images analysed again another way "
                       "(no rendering): each method's constants, bias and z")
    r.add_argument("session", help="a calibration session's folder (bcam-lab calibrate --out, "
                   "or a sweep's sessions/NAME)")
    r.add_argument("--analyses", default="field,light,model",
                   help="field, light and/or model (as sweep --analyses); default all")
    r.add_argument("--json", action="store_true", help="one JSON object on stdout")
    r.set_defaults(run=reanalyse)
