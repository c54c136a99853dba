"""The arguments of a lab's day (argparse only, so that `lab.cli` starts fast):
`bcam-lab calibrate-block` and the options `calibrate --apparatus FILE` adds.

Order of calls: `lab.cli.build_parser` calls `add_block_parser(sub, run, ...)` once and
`add_flow_options(calibrate_parser)` on the calibrate command; the commands themselves are
`lab.flow_command`'s.
"""
from __future__ import annotations

from .inputs import integer

BLOCK_EXAMPLE = """example (the stand-in server: python -m hardware.standin_server --port 1090):
  bcam-lab calibrate-block --camera "lwdaq://127.0.0.1:1090?driver=127.0.0.1" \\
      --positioner standin --out runs/block --append-to lab.db
  bcam-lab calibrate --apparatus runs/block/apparatus.txt --append-to lab.db \\
      --camera "lwdaq://127.0.0.1:1090?driver=127.0.0.1&id=C1" --positioner standin \\
      --out runs/C1"""


def add_flow_options(p) -> None:
    """calibrate's options for the camera's data alone (with --apparatus)."""
    p.add_argument("--one-source-at-a-time", action="store_true",
                   help="with --apparatus: one image per source (32) instead of the four "
                        "sources flashed together and identified (8, the default)")
    p.add_argument("--exposures", type=integer, default=1,
                   help="with --apparatus: exposures of each image, their spots averaged "
                        "and their scatter the spot noise (default 1; 1 to 100)")


def add_block_parser(sub, run, record_options, sensor_code) -> None:
    """`calibrate-block`: its parser, run by `run` (record_options and sensor_code: the
    CLI's own helpers for the database entries' options)."""
    import argparse
    b = sub.add_parser(
        "calibrate-block", epilog=BLOCK_EXAMPLE, formatter_class=argparse.RawTextHelpFormatter,
        help="the source block calibrated once (stage scan, block, granite bar), written "
             "as an apparatus measurement for the cameras after it (calibrate --apparatus)")
    b.add_argument("--bench", help="bench description (TOML); default: the note's bench")
    b.add_argument("--out", default="runs/block",
                   help="the session folder (default runs/block): images, apparatus.txt, "
                        "block.json and the block camera's own calibration")
    b.add_argument("--seed", type=integer, default=1)
    b.add_argument("--resume", action="store_true", help="go on with the session in --out")
    b.add_argument("--spp", type=integer, default=16, help="rays per pixel of each spot region")
    b.add_argument("--camera", default="simulated",
                   help="simulated (default), lwdaq://HOST:PORT?driver=IP&... or replay:DIR")
    b.add_argument("--positioner", choices=("manual", "none", "standin"),
                   help="who moves camera and block (default: manual for lwdaq)")
    b.add_argument("--apparatus", help="database file with the CMM's apparatus measurement: "
                   "its balls and ranges (cameras other than simulated; default: the "
                   "bench's nominal ones)")
    b.add_argument("--tracer", choices=("mitsuba", "mitsuba-ccd", "reference"),
                   default="mitsuba")
    b.add_argument("--source", choices=("model", "uniform"), default="model")
    b.add_argument("--errors", help="the virtual bench's error terms, as for calibrate")
    record_options(b)
    b.add_argument("--sensor-code", type=sensor_code,
                   help="signed sensor code (default: from --calibration-type, else the "
                        "images' sensor, front-facing)")
    b.add_argument("--json", action="store_true", help="print block.json's content")
    b.add_argument("--strict", action="store_true",
                   help="exit with code 3 when the block camera's verdict FAILs")
    b.set_defaults(run=run)
