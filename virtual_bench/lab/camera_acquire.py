"""Taking a camera's data images with feedback: each image's spots shown as it comes, its
warnings, and a retake when the operator asks.

Order of calls: `take_images(camera, session, plan, apparatus=..., code_of=...)` takes
every shot of the plan (`lab.plan.camera_plan`) that the session lacks, as `lab.acquire`
does (the positioner asked for each new pose first, each image's shot named to the
camera, each image written with its spots before the next is taken), and after each
image: its spots by source (`lab.flash_spots`: the lit sources found and, flashed
together, identified), the feedback lines to `say` ("image k of N", each source's
position, peak and pixel count, the warnings: saturation, bounds, a missing spot, spots
that cannot be told apart, the camera's own), and, where the image has warnings, the
positioner's review (`hardware.adapter.Positioner.review`: a person may have it taken
again; the image kept is the last one taken). code_of(sensor name) gives the signed sensor
code (the facing decides the expected pattern), known from the first image's size. It
fits nothing.
"""
from __future__ import annotations

import sys
from collections.abc import Callable

from virtual_bench.core.apparatus import Apparatus
from virtual_bench.core.sensors import sensor_for_size

from .flash_spots import ImageSpots, expected_xy_um, image_spots
from .measure import THRESHOLD
from .picture import picture_lines
from .plan import Shot
from .session import Session

#: The most times one image is taken again on the operator's request.
MAX_RETAKES = 20


def stderr_lines(lines: list[str]) -> None:
    """The default feedback: each line on stderr, prefixed `bcam-lab: `."""
    for line in lines:
        print(f"bcam-lab: {line}", file=sys.stderr, flush=True)


def image_sensor(img, name: str) -> str:
    """The sensor of an image (its own, else the one its size is); ValueError if none."""
    sensor = img.sensor or getattr(sensor_for_size(img.pixels.shape[1], img.pixels.shape[0]),
                                   "name", None)
    if sensor is None:
        raise ValueError(f"image {name}: no known sensor for its size "
                         f"{img.pixels.shape[1]} x {img.pixels.shape[0]}")
    return sensor


def analyse_image(img, shot: Shot, apparatus: Apparatus, code_of: Callable[[str], int],
                  threshold: str) -> ImageSpots:
    """The image's spots by source (`lab.flash_spots`), with the expected pattern of the
    apparatus for the camera's facing when several sources are lit."""
    expected = None
    if len(shot.lit) > 1:
        expected = expected_xy_um(apparatus, shot, code_of(image_sensor(img, shot.name)))
    return image_spots(img, shot, threshold=threshold, expected=expected,
                       source_ids=apparatus.source_ids)


def take_images(camera, session: Session, plan: list[Shot], *, apparatus: Apparatus,
                code_of: Callable[[str], int], positioner=None, threshold: str = THRESHOLD,
                say: Callable[[list[str]], None] = stderr_lines,
                picture: bool | None = None) -> int:
    """Take every shot of plan the session lacks, with feedback (module docstring);
    returns how many images were kept (retakes not counted). picture: a small picture of
    each image after its lines (`lab.picture`; default: when stderr is a terminal)."""
    picture = sys.stderr.isatty() if picture is None else picture
    taken, n = 0, len(plan)
    before = sum(session.done(s.name) for s in plan)
    if before:
        say([f"resuming: {before} of {n} images were taken before"])
    pose, skip = None, False
    for index, shot in enumerate(plan):
        here = (shot.orientation_deg, shot.range_name, shot.stage_mm)
        if session.done(shot.name):
            continue
        if positioner is not None and here != pose:
            pose = here
            skip = positioner.move_to(orientation_deg=shot.orientation_deg,
                                      range_name=shot.range_name,
                                      stage_mm=shot.stage_mm) == "skip"
        if skip and here == pose:
            say([f"image {index + 1} of {n}: {shot.name} skipped (left for --resume)"])
            continue
        for attempt in range(MAX_RETAKES + 1):
            if positioner is not None:
                positioner.announce(shot.name)
            img = camera.take_image(shot=shot.name, orientation_deg=shot.orientation_deg,
                                    range_name=shot.range_name, source_ids=list(shot.lit),
                                    stage_mm=shot.stage_mm)
            found = analyse_image(img, shot, apparatus, code_of, threshold)
            lines = found.feedback(index + 1, n)
            if attempt:
                lines[0] += f" (taken again, {attempt})"
            say(lines + (picture_lines(img) if picture else []))
            if not found.warnings or positioner is None or attempt == MAX_RETAKES \
                    or positioner.review(lines) != "retake":
                break
        img.metadata["shot"] = {**shot.to_json(), "index": index}
        session.record(shot.name, img, {**found.to_json(), "threshold_text": threshold})
        taken += 1
    return taken
