"""Taking an acquisition plan with any camera: each image written as it comes.

Order of calls: `acquire(camera, session, plan, positioner=...)` takes every shot of the
plan (`lab.plan`) that the session (`lab.session`) lacks, asks the positioner for each new
pose first, names each image's shot to the camera (its identity: a resumed session takes
exactly the shots it lacks, each the same image it would have been) and records each image
with its spot (`lab.measure.spot_of`) before the next is taken (with the camera's own warnings about it, e.g. a System Server whose spot differs
from the lab's). The camera is any `hardware.adapter.CameraAdapter`, reaching here as an
object; one with a `prefetch(shots)` (`lab.render_ahead`) is given the missing shots
first, to render them ahead.
It analyses nothing beyond the one spot it records with each image.
"""
from __future__ import annotations

import os

from .measure import THRESHOLD, spot_of
from .plan import Shot
from .session import Session


def acquire(camera, session: Session, plan: list[Shot], *, positioner=None,
            progress=None, threshold: str = THRESHOLD) -> int:
    """Take every shot of plan that the session lacks; returns how many were taken.
    Each image is written (with its spot) before the next is taken. With a positioner
    (hardware.positioner), each new pose is asked for first; a skipped pose's shots are
    left for a resumed session. progress: called with each shot taken (an
    `lab.progress.ImageProgress` is started with the plan and the shots already taken)."""
    taken = 0
    pose, skip = None, False
    if progress is not None and hasattr(progress, "start"):  # lab.progress.ImageProgress
        progress.start(len(plan), sum(session.done(s.name) for s in plan),
                       os.path.basename(os.path.normpath(session.root)) or "images")
    if hasattr(camera, "prefetch"):  # lab.render_ahead: every missing image submitted now
        camera.prefetch([s for s in plan if not session.done(s.name)])
    for index, shot in enumerate(plan):
        here = (shot.orientation_deg, shot.range_name, shot.stage_mm)
        if positioner is not None and not session.done(shot.name) and here != pose:
            pose = here
            skip = positioner.move_to(orientation_deg=shot.orientation_deg,
                                      range_name=shot.range_name,
                                      stage_mm=shot.stage_mm) == "skip"
        if skip and here == pose:
            continue
        if not session.done(shot.name):
            if positioner is not None:
                positioner.announce(shot.name)
            img = camera.take_image(shot=shot.name, orientation_deg=shot.orientation_deg,
                                    range_name=shot.range_name, source_ids=[shot.source_id],
                                    stage_mm=shot.stage_mm)
            img.metadata["shot"] = {**shot.to_json(), "index": index}
            spot = spot_of(img, threshold=threshold)
            spot["warnings"] = spot["warnings"] + list(img.metadata.get("warnings", []))
            session.record(shot.name, img, spot)
            taken += 1
            if progress:  # a shot taken (the done ones were counted at the start)
                progress(shot)
    return taken
