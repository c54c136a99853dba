"""The spots of a session's images: the field's analysis of each, and the 64 numbers.

Order of calls: `spot_of(image, threshold=...)` measures one image's brightest spot with
the field's analysis (`core.spots`; the camera's threshold, default `THRESHOLD`);
`measure(session, plan)` reads every image of the plan back from the session and
measures it again -> ({shot name: (x_um, y_um)}, {shot name: why it is left out});
`for_fits(spots, excluded)` gives the spots the fits use (NaN where left out);
`data_spots(spots, plan, source_ids)` picks the data step's 64 numbers out of them (NaN
for an image without a spot; `data_index` places one shot among them); `image_warnings(session, plan)` the warnings of each image
(the camera's own among them, e.g. a System Server's spot differing from the lab's).
A spot that touches the analysis bounds is measured (and kept as measured) but left out
of every fit: its centroid is biased. It fits nothing.
"""
from __future__ import annotations

import numpy as np

from virtual_bench.core.apparatus import ORIENTATIONS_DEG, RANGE_NAMES
from virtual_bench.core.spots import find_spots

from .plan import Shot
from .session import Session, SessionError

THRESHOLD = "10 #"
TOUCHES = "touches the analysis bounds: its centroid is biased"


def spot_of(image, *, threshold: str = THRESHOLD) -> dict:
    """The brightest spot of image by the field's analysis, as a plain dict (x_um, y_um,
    the field's other numbers, the lab's sigma, touches_bounds and the warnings); None
    fields if none."""
    a = find_spots(image, threshold, num_spots=1)
    if not a.spots:
        return {"x_um": None, "y_um": None, "threshold_text": threshold,
                "warnings": a.warnings}
    s = a.spots[0]
    return {"x_um": s.x_um, "y_um": s.y_um, "num_pixels": s.num_pixels, "peak": s.peak,
            "accuracy_um": s.accuracy_um, "threshold": s.threshold, "sigma_um": s.sigma_um,
            "touches_bounds": s.touches_bounds, "threshold_text": threshold,
            "warnings": a.warnings}


SPOT_SOURCES = ("field", "render")


def measure(session: Session, plan: list[Shot], *, threshold: str = THRESHOLD,
            source: str = "field") -> tuple[dict, dict]:
    """({shot name: (x_um, y_um)}, {shot name: reason}) measured again from the session's
    image files (source "field"; the second dict names the spots that touch the analysis
    bounds), or the renderer's noise-free centroid of the light from each sidecar
    ("render": the simulated camera's truth, for studies with the spot noise off)."""
    if source not in SPOT_SOURCES:
        raise ValueError(f"spot source {source!r}: expected one of {', '.join(SPOT_SOURCES)}")
    out, excluded = {}, {}
    for shot in plan:
        img, meta = session.load(shot.name)
        check_recorded(shot, meta, session)
        if source == "render":
            out[shot.name] = tuple(meta["spots"][0]["centroid_um"])
            continue
        s = spot_of(img, threshold=threshold)
        # an image without a spot is a missing number (NaN), named by its sidecar's warnings
        out[shot.name] = (np.nan, np.nan) if s["x_um"] is None else (s["x_um"], s["y_um"])
        if s.get("touches_bounds"):
            excluded[shot.name] = TOUCHES
    return out, excluded


def check_recorded(shot: Shot, meta: dict, session: Session) -> None:
    """SessionError where an image's sidecar records another shot than the plan's (another
    plan resumed in this session, or an edited sidecar)."""
    recorded = meta.get("shot")
    want = shot.to_json()
    if not isinstance(recorded, dict) or any(recorded.get(k) != v for k, v in want.items()):
        raise SessionError(f"{session.images}/{shot.name}.json: records the shot "
                           f"{recorded!r}, the plan's is {want}: another plan, or an edited "
                           "sidecar")


def image_warnings(session: Session, plan: list[Shot]) -> dict[str, list[str]]:
    """{shot name: the warnings recorded with its image} for every shot the session has."""
    out = {}
    for shot in plan:
        if session.done(shot.name):
            out[shot.name] = list(session.load(shot.name)[1].get("spot", {}).get("warnings", []))
    return out


def for_fits(spots: dict, excluded: dict) -> dict:
    """The spots the fits use: those left out are (NaN, NaN)."""
    return {k: (np.nan, np.nan) if k in excluded else v for k, v in spots.items()}


def data_index(shot: Shot, source_ids) -> tuple[int, int, int]:
    """(range, orientation, source) of a data shot among the 64 numbers (2, 4, 4, 2)."""
    return (RANGE_NAMES.index(shot.range_name), ORIENTATIONS_DEG.index(shot.orientation_deg),
            [int(i) for i in source_ids].index(shot.source_id))


def data_spots(spots: dict, plan: list[Shot], source_ids) -> np.ndarray:
    """The 64 numbers (2, 4, 4, 2) um of the data step, [range, orientation, source, xy]."""
    out = np.full((2, 4, 4, 2), np.nan)
    for shot in plan:
        if shot.step == "data":
            out[data_index(shot, source_ids)] = spots[shot.name]
    return out
