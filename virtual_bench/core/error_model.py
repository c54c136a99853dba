"""The bench's error model: every error a virtual calibration can have, by name, with its
size, where the size comes from, and whether the note states it or the lab inferred it.

Order of calls: the bench file's `[errors.<name>]` tables (validated by `core.bench`
against `SCHEMA`, each with `on` and its sizes) -> `ErrorModel.from_bench(bench)`;
`model.with_switches("all,-cmm")` (the CLI's `--errors`) or `model.only(name)` switch
terms on and off; `model.size(name, field)` is the size a simulation draws with (0 when
the term is off). `TERMS` is the one place where each term's origin is stated; the
README's "Error model" section and the report's closure section quote it.

This module holds numbers and names; it draws nothing (`core.placements`,
`core.apparatus_errors` do) and knows nothing of images.
"""
from __future__ import annotations

from dataclasses import dataclass, field

#: Where a size comes from: stated in the note, inferred from the note's published
#: figures (how: the term's basis), or the lab's assumption (neither).
ORIGINS = ("note", "inferred", "assumed")


@dataclass(frozen=True)
class ErrorTerm:
    """One error source: its sizes {field: unit and meaning}, what it does, the origin of
    its default size (ORIGINS) and the basis of that size, and whether it changes the
    images (False: an analysis-only term, which a re-analysis of the same images can
    switch)."""

    name: str
    what: str
    sizes: dict = field(default_factory=dict)
    origin: str = "assumed"
    basis: str = ""
    changes_images: bool = True


TERMS: tuple[ErrorTerm, ...] = (
    ErrorTerm("spot_noise", "the CCD's noise ([exposure], [camera.ccd]) and the field's "
              "threshold analysis of every image; off: the render's noise-free light centroids",
              {}, "note", "the sensor's noise and response measured on the field's real "
              "TC255P images (benchmarks/real_images.py)", changes_images=False),
    ErrorTerm("cmm", "the CMM's measurement of the roll cage's balls in each orientation",
              {"accuracy_mm": "one offset of a whole measurement, 3-D RMS",
               "repeatability_mm": "each ball on its own, 3-D RMS"},
              "note", "note 2.3: the CMM's stated 7.6 um accuracy and 2.2 um repeatability",
              changes_images=False),
    ErrorTerm("block_calibration", "the micrometer stage's scale error in the source block's "
              "calibration (4.1.1); off: the fits are given the block's true source positions",
              {"stage_scale": "the stage's travel error, a fraction, 1-sigma"},
              "assumed", "a micrometer stage good to 0.02 %"),
    ErrorTerm("camera_seating", "the camera placed on its balls in the roll cage, once per "
              "calibration (5.1.2): one rigid error for every orientation and range",
              {"translation_mm": "per axis, 1-sigma", "rotation_mrad": "per axis, 1-sigma"},
              "assumed", "a kinematic mount's repeatability"),
    ErrorTerm("cage_placement", "the roll cage placed on its brass base for each image set, "
              "8 per calibration (5.1.2): a rigid error per orientation and range",
              {"translation_mm": "per axis, 1-sigma", "rotation_mrad": "per axis, 1-sigma"},
              "inferred", "Table 7 (repeatability): its Px, Py, tx, ty std, after the "
              "spot noise's share (benchmarks/infer_error_sizes.py)"),
    ErrorTerm("block_range", "the source block's range when it is placed, twice per "
              "calibration (near, far; 5.1.2): an error along z per placement",
              {"sigma_mm": "the near placement's, 1-sigma",
               "sigma_far_mm": "the far placement's, 1-sigma"}, "inferred",
              "Table 7 (repeatability): its Pz std after the spot noise's share, the same at "
              "both placements (F follows; benchmarks/infer_error_sizes.py, which also gives "
              "the near and far sizes that meet Pz and F together)"),
    ErrorTerm("block_rotation", "the source block's rotation about z when it is placed, "
              "twice per calibration: the granite bar's correction is measured once",
              {"sigma_mrad": "per placement, 1-sigma"}, "inferred",
              "Table 7 (repeatability): its psi std, the repeat keeping the first's rotation "
              "bias (benchmarks/infer_error_sizes.py)"),
    ErrorTerm("block_transverse", "the source block's transverse position when it is "
              "placed, twice per calibration: the fits take one offset for both",
              {"sigma_mm": "per placement and axis, 1-sigma"}, "assumed",
              "a block slid along a straightedge on a flat table; the analytic fit's flips "
              "cancel it, the joint fit's single offset does not (0.3 mm gives it Pz errors "
              "of ~20 mm)"),
    ErrorTerm("mirror_figure", "the mirrors' and the IR filter's figure ([camera.mirror1], "
              "[camera.mirror2], [camera.filter]); off: flat surfaces", {}, "assumed",
              "the bench file's figure"),
    ErrorTerm("freiburg_sources", "the Freiburg stations' source positions against their "
              "mechanical reference (the 'mechanical' bearings of 5.2), each setup its own",
              {"sigma_mm": "the 4.4 m setup's, per source and axis, 1-sigma",
               "sigma_16m_mm": "the 16 m setup's (its stations over 16 m of bench), the same"},
              "inferred",
              "the 4 m sagitta (7.2 urad) for the 4.4 m setup; the 16 m test's errors "
              "scaling as 1/range (6 urad at 4 m, 2 urad at 12 m) for the 16 m setup "
              "(benchmarks/infer_error_sizes.py)"),
    ErrorTerm("freiburg_mount", "the Freiburg CMM's measurement of each camera's three "
              "balls in situ: the camera's frame as the mechanical bearings take it",
              {"sigma_mm": "per ball and axis, 1-sigma"}, "inferred",
              "the 4 m test's 42 urad absolute error beyond what the calibration and the "
              "sources give (benchmarks/infer_error_sizes.py)"),
    ErrorTerm("freiburg_spot_noise", "the Freiburg images' noise and analysis; each spot "
              "the mean of images_averaged images; off: noise-free light centroids",
              {"images_averaged": "images per spot, averaged"}, "note",
              "note 5.2.1: each BCAM took around 16 measurements of each spot",
              changes_images=False),
    ErrorTerm("analytic_d_grid", "the note's analytic program found D by successive "
              "approximation in steps of 0.02 % (solvers.analytic, d_method='successive'); "
              "off: the least-squares D", {}, "note",
              "note 4.2.1's search, and Table 7: every D difference a multiple of 0.0002",
              changes_images=False),
)
NAMES: tuple[str, ...] = tuple(t.name for t in TERMS)
BY_NAME: dict[str, ErrorTerm] = {t.name: t for t in TERMS}
#: The integer sizes (counts); the others are floats >= 0.
INTEGER_SIZES = {("freiburg_spot_noise", "images_averaged")}
#: The largest size the bench file may give each term (its unit as TERMS has it): ten or
#: more times the default and past anything a bench of the note's kind has, while a
#: 5-sigma draw still leaves the sources in the camera's view and a Freiburg task in
#: memory, and the fits' residuals under their 100 um limit of a physical camera (a size
#: beyond them failed only after the images were rendered). The CMM's 0.1 mm is 13 times
#: its stated accuracy (one offset), its 0.01 mm 4.5 times its repeatability (each ball
#: on its own, so a frame turned per orientation: 0.02 mm with the rotations below left no
#: physical camera, 0.03 alone none); a cage rotation per image set of 0.1 mrad moves a
#: spot 15 um at 1.2 m, the seating's 0.5 mrad (once: the fit takes it) 0.08 mm (3 mrad
#: put a source off the CCD); the block's transverse 1 mm moves a spot 0.13 mm a sigma;
#: images_averaged as the CLI's --exposures (lab.plan.MAX_EXPOSURES). All at their
#: limits at once, a quick calibration runs (and its verdict FAILs).
SIZE_LIMITS: dict[tuple[str, str], float] = {
    ("cmm", "accuracy_mm"): 0.1, ("cmm", "repeatability_mm"): 0.01,
    ("block_calibration", "stage_scale"): 0.01,
    ("camera_seating", "translation_mm"): 1.0, ("camera_seating", "rotation_mrad"): 0.5,
    ("cage_placement", "translation_mm"): 1.0, ("cage_placement", "rotation_mrad"): 0.1,
    ("block_range", "sigma_mm"): 10.0, ("block_range", "sigma_far_mm"): 10.0,
    ("block_rotation", "sigma_mrad"): 10.0,
    ("block_transverse", "sigma_mm"): 1.0,
    ("freiburg_sources", "sigma_mm"): 1.0, ("freiburg_sources", "sigma_16m_mm"): 1.0,
    ("freiburg_mount", "sigma_mm"): 0.1, ("freiburg_spot_noise", "images_averaged"): 100,
}


def schema() -> dict[str, dict[str, tuple]]:
    """The bench file's [errors.<name>] tables for `core.bench.SCHEMA`."""
    out = {}
    for t in TERMS:
        fields = {"on": (bool, None)}
        for f in t.sizes:
            fields[f] = (int if (t.name, f) in INTEGER_SIZES else float, None)
        out[f"errors.{t.name}"] = fields
    return out


class ErrorModelError(ValueError):
    """A switch list that names no term; the message lists the valid names."""


@dataclass(frozen=True)
class ErrorModel:
    """The sizes the bench states {name: {field: size}} and which terms are on."""

    sizes: dict
    on: frozenset

    @classmethod
    def from_bench(cls, bench) -> "ErrorModel":
        """The bench's [errors] tables (every term's sizes; `on` as the bench sets it)."""
        errs = bench["errors"]
        return cls({n: {f: v for f, v in errs[n].items() if f != "on"} for n in NAMES},
                   frozenset(n for n in NAMES if errs[n]["on"]))

    def is_on(self, name: str) -> bool:
        _check(name)
        return name in self.on

    def size(self, name: str, size_field: str) -> float:
        """The size a simulation uses: the bench's, or 0 when the term is off."""
        _check(name)
        if size_field not in BY_NAME[name].sizes:
            raise ErrorModelError(f"error term {name!r} has no size {size_field!r}: expected "
                                  f"one of {', '.join(BY_NAME[name].sizes) or 'none'}")
        return self.sizes[name][size_field] if name in self.on else 0

    def only(self, name: str | None) -> "ErrorModel":
        """Every term off but `name` (None: all off), at the bench's sizes."""
        if name is not None:
            _check(name)
        return ErrorModel(self.sizes, frozenset([] if name is None else [name]))

    def switched(self, **on: bool) -> "ErrorModel":
        """The same model with the named terms switched, e.g. switched(cmm=False)."""
        for n in on:
            _check(n)
        return ErrorModel(self.sizes, frozenset(n for n in NAMES if on.get(n, n in self.on)))

    def with_switches(self, text: str) -> "ErrorModel":
        """The CLI's `--errors`: a comma list of `all`, `none`, names (on) and `-name`
        (off), read left to right from the bench's own switches, e.g. "none,spot_noise",
        "all,-cmm", "-mirror_figure"."""
        on = set(self.on)
        words = [w.strip() for w in text.split(",") if w.strip()]
        if not words:
            raise ErrorModelError(f"{text!r}: expected a comma list of all, none, names and "
                                  "-names, e.g. all,-cmm")
        for word in words:
            if word in ("all", "none"):
                on = set(NAMES) if word == "all" else set()
                continue
            name = word[1:] if word.startswith("-") else word
            _check(name)
            (on.discard if word.startswith("-") else on.add)(name)
        return ErrorModel(self.sizes, frozenset(on))

    def to_json(self) -> dict:
        """{name: {"on": bool, size: value}} in TERMS' order."""
        return {n: {"on": n in self.on, **self.sizes[n]} for n in NAMES}

    @classmethod
    def from_json(cls, d: dict) -> "ErrorModel":
        return cls({n: {f: v for f, v in d[n].items() if f != "on"} for n in NAMES},
                   frozenset(n for n in NAMES if d[n]["on"]))


def _check(name: str) -> None:
    if name not in BY_NAME:
        raise ErrorModelError(f"error term {name!r}: expected one of all, none, "
                              + ", ".join(NAMES) + " (a leading - switches one off)")


def origins_table() -> list[dict]:
    """Every term with its origin and basis, for the report and the README."""
    return [{"name": t.name, "what": t.what, "origin": t.origin, "basis": t.basis,
             "sizes": dict(t.sizes), "changes_images": t.changes_images} for t in TERMS]
