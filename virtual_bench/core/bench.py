"""The bench description: a BCAM's optics, the roll cage, the source block, the exposure.

Order of calls: `load_bench(path)` (or `default_bench()`, the note's apparatus, read from
the packaged `core/default_bench.toml`) -> `Bench`; `bench.apparatus()` gives the true
`Apparatus` of the roll cage and block; `bench.to_dict()` is what sidecars record.
Every dimension has its unit in its name (mm, mrad, deg, nm, waves at `wavelength_nm`).
Every number is checked when the bench is loaded, with the file and the field named: of
its kind and shape, finite, inside its RANGES (or within GENERIC_LIMIT), so that no NaN,
infinity, 1e308 or a mesh of a billion vertices reaches the renderer; and every value the
field's database files carry (the camera's id) is one word they can hold.
This module validates and holds numbers; it builds no geometry (see `scenes.optics`).
"""
from __future__ import annotations

import copy
import os
import re
import tomllib
from dataclasses import dataclass
from importlib import resources

import numpy as np

from .apparatus import Apparatus
from .database import check_word
from .reading import NotRegularFile, open_regular
from .error_model import SIZE_LIMITS, ErrorModel, schema as error_schema
from .height_map import HeightMapError, check_covers, read_height_map
from .note_bench import note_apparatus
from .sensors import sensor_by_name

LENS_KINDS = ("thick", "thin")
#: Zernike terms a figure may have: Noll indices 1 ..  ZERNIKE_MAX_J (radial orders <= 10).
ZERNIKE_MAX_J = 66
#: The kind of a Zernike table: {"Z<Noll j>": waves}, e.g. {Z6 = 0.5, Z8 = -0.2}.
ZERNIKE = "zernike"
#: The kind of a file name (a str; relative names are taken from the bench file's folder).
PATH = "path"

#: The schema: table -> key -> (kind, shape or None). kind is float, int, str, bool,
#: ZERNIKE or PATH.
SCHEMA: dict[str, dict[str, tuple]] = {
    "": {"name": (str, None), "wavelength_nm": (float, None)},
    "camera": {"sensor": (str, None), "id": (str, None)},
    "camera.lens": {"kind": (str, None), "centre_mount_mm": (float, (3,)),
                    "focal_length_mm": (float, None), "radius_front_mm": (float, None),
                    "radius_back_mm": (float, None), "centre_thickness_mm": (float, None),
                    "index": (float, None), "clear_radius_mm": (float, None)},
    "camera.filter": {"present": (bool, None), "thickness_mm": (float, None),
                      "index": (float, None), "gap_mm": (float, None),
                      "radius_mm": (float, None), "wedge_mrad": (float, None),
                      "front_zernike_waves": (ZERNIKE, None),
                      "back_zernike_waves": (ZERNIKE, None)},
    "camera.stop": {"diameter_mm": (float, None), "distance_behind_lens_mm": (float, None),
                    "offset_mm": (float, (2,))},
    "camera.fold": {"mirror1_distance_mm": (float, None),
                    "mirror_separation_mm": (float, None), "ccd_path_mm": (float, None),
                    "ccd_shift_mm": (float, (2,)), "ccd_rotation_mrad": (float, None)},
    "camera.mirror1": {"half_size_mm": (float, None), "sag_spherical_waves": (float, None),
                       "sag_cylindrical_waves": (float, None),
                       "cylinder_axis_deg": (float, None),
                       "zernike_waves": (ZERNIKE, None), "zernike_radius_mm": (float, None),
                       "height_map_file": (PATH, None),
                       "height_map_spacing_mm": (float, None),
                       "tilt_mrad": (float, (2,)), "decentre_mm": (float, (2,)),
                       "grid": (int, None)},
    "camera.ccd": {"diffusion_fraction": (float, None), "diffusion_length_um": (float, None),
                   "column_offset_sigma_counts": (float, None),
                   "pixel_response_sigma": (float, None), "hot_pixel_fraction": (float, None),
                   "hot_pixel_mean_counts": (float, None), "fixed_pattern_seed": (int, None)},
    "roll_cage": {"tilt_mrad": (float, (3,)), "ball_distance_mm": (float, None),
                  "pivot_z_global_mm": (float, None)},
    "source_block": {"sources_xy_global_mm": (float, (4, 2)), "source_ids": (int, (4,)),
                     "rotation_mrad": (float, None), "offset_xy_mm": (float, (2,)),
                     "ranges_z_global_mm": (float, (2,)),
                     "hole_small_diameter_mm": (float, None),
                     "hole_large_diameter_mm": (float, None), "hole_depth_mm": (float, None),
                     "outer_sources_xy_offset_mm": (float, (2,))},
    "source_block.led": {"wavelength_nm": (float, None), "die_size_mm": (float, None),
                         "distance_behind_opal_mm": (float, None), "offset_mm": (float, (2,)),
                         "tilt_mrad": (float, (2,)), "radiance_gradient": (float, (2,)),
                         "opal_transmittance": (float, None),
                         "opal_reflectance": (float, None), "bandwidth_nm": (float, None),
                         "bandwidth_samples": (int, None)},
    "exposure": {"peak_electrons": (float, None), "full_well_electrons": (float, None),
                 "gain_electrons_per_count": (float, None), "dark_counts": (float, None),
                 "read_noise_electrons": (float, None), "bits": (int, None)},
}
SCHEMA["camera.mirror2"] = SCHEMA["camera.mirror1"]
SCHEMA["errors"] = {}
SCHEMA.update(error_schema())  # [errors.<name>]: on and the sizes (core.error_model)
#: The fields that give a surface its figure, and their value for a perfect surface:
#: `Bench.with_flat_mirrors` sets every one of them, so a new figure field added here is
#: switched off wherever the lab asks for flat mirrors. The IR filter plate's faces are
#: figured surfaces too and are listed; tilts, decentres and the filter's wedge are
#: alignment, not figure, and are not.
FIGURE_FIELDS: dict[str, dict[str, object]] = {
    **{f"camera.mirror{k}": {"sag_spherical_waves": 0.0, "sag_cylindrical_waves": 0.0,
                             "zernike_waves": {}, "height_map_file": ""} for k in (1, 2)},
    "camera.filter": {"front_zernike_waves": {}, "back_zernike_waves": {}}}
#: What makes the optics ideal beyond flat mirrors: a thin lens, no IR filter plate and
#: mirrors where the design puts them (no tilt, no decentre).
IDEAL_OPTICS: dict[str, dict[str, object]] = {
    "camera.lens": {"kind": "thin"}, "camera.filter": {"present": False},
    **{f"camera.mirror{k}": {"tilt_mrad": [0.0, 0.0], "decentre_mm": [0.0, 0.0]}
       for k in (1, 2)}}
POSITIVE = {"wavelength_nm", "focal_length_mm", "radius_front_mm", "radius_back_mm",
            "centre_thickness_mm", "index", "clear_radius_mm", "thickness_mm", "radius_mm",
            "diameter_mm", "mirror1_distance_mm", "mirror_separation_mm", "ccd_path_mm",
            "half_size_mm", "grid", "ball_distance_mm", "hole_small_diameter_mm",
            "hole_large_diameter_mm", "hole_depth_mm", "die_size_mm",
            "distance_behind_opal_mm", "opal_transmittance", "peak_electrons",
            "full_well_electrons", "gain_electrons_per_count", "zernike_radius_mm",
            "height_map_spacing_mm", "bandwidth_samples", "diffusion_length_um"}
#: Fields that must lie in [0, 1].
FRACTIONS = {"opal_transmittance", "opal_reflectance", "diffusion_fraction",
             "hot_pixel_fraction"}
#: Fields that must not be negative.
NON_NEGATIVE = {"dark_counts", "read_noise_electrons", "bandwidth_nm",
                "column_offset_sigma_counts", "pixel_response_sigma", "hot_pixel_mean_counts"}


#: The range (low, high), inclusive, of the numbers of a field ("table.key", each element of
#: an array, each term of a Zernike table); a number of a field not named here lies within
#: +-GENERIC_LIMIT (mm, mrad, waves, counts: 100 m, 100 rad, far beyond any bench). Limits
#: of what the renderer can hold, not of a good design: grid (the mirror mesh has grid^2
#: vertices), the wavelengths averaged over, the exposure's counts.
GENERIC_LIMIT = 1e5
RANGES: dict[str, tuple[float, float]] = {
    "wavelength_nm": (100.0, 20000.0), "source_block.led.wavelength_nm": (100.0, 20000.0),
    "camera.lens.index": (1.0, 4.0), "camera.filter.index": (1.0, 4.0),
    "camera.mirror1.grid": (3, 1001), "camera.mirror2.grid": (3, 1001),
    "camera.mirror1.cylinder_axis_deg": (-360.0, 360.0),
    "camera.mirror2.cylinder_axis_deg": (-360.0, 360.0),
    "camera.ccd.fixed_pattern_seed": (0, 2**32 - 1),
    "source_block.source_ids": (0, 9999), "source_block.led.bandwidth_samples": (1, 64),
    "exposure.peak_electrons": (0.0, 1e9), "exposure.full_well_electrons": (0.0, 1e9),
    "exposure.gain_electrons_per_count": (1e-3, 1e6), "exposure.dark_counts": (0.0, 65535.0),
    "exposure.read_noise_electrons": (0.0, 1e6),
}


class BenchError(ValueError):
    """A bench description that cannot be used; the message names file, field, expectation."""


@dataclass(frozen=True)
class Bench:
    """A validated bench description. `data` is the nested dict of the TOML tables."""

    data: dict
    source: str = "<default>"

    def __getitem__(self, table: str) -> dict:
        """The table 'camera.lens' etc. as a dict (a copy: a Bench is immutable)."""
        node = self.data
        for part in [p for p in table.split(".") if p]:
            node = node[part]
        return copy.deepcopy(node)

    @property
    def wavelength_nm(self) -> float:
        return float(self.data["wavelength_nm"])

    def to_dict(self) -> dict:
        """The whole description as plain JSON-ready data."""
        return copy.deepcopy(self.data)

    def with_values(self, **changes) -> "Bench":
        """A new validated bench with `table__key=value` changes, e.g.
        `camera__lens__kind="thin"`."""
        data = copy.deepcopy(self.data)
        for name, value in changes.items():
            *tables, key = name.split("__")
            node = data
            for t in tables:
                node = node[t]
            if key not in node:
                raise BenchError(f"{self.source}: no field {'.'.join(tables + [key])}")
            node[key] = value
        return bench_from_dict(data, source=f"{self.source} (modified)")

    def with_tables(self, changes: dict[str, dict]) -> "Bench":
        """A new validated bench with {table: {key: value}} changes, e.g.
        `{"camera.lens": {"kind": "thin"}}`."""
        return self.with_values(**{f"{t.replace('.', '__')}__{k}": v
                                   for t, fields in changes.items() for k, v in fields.items()})

    def with_flat_mirrors(self) -> "Bench":
        """The same bench with perfect surfaces: every field of FIGURE_FIELDS at its flat
        value (both mirrors' figures and the IR filter plate's faces). Tilts, decentres
        and the filter's wedge stay as they are (they are alignment, not figure)."""
        return self.with_tables(FIGURE_FIELDS)

    def with_ideal_optics(self) -> "Bench":
        """The same bench with ideal optics (thin lens, no filter plate, flat mirrors): the
        camera whose nine constants `scenes.optics.Optics.ideal_camera` gives exactly."""
        return self.with_flat_mirrors().with_tables(IDEAL_OPTICS)

    def has_flat_mirrors(self) -> bool:
        """True when every figure field is at its flat value."""
        return all(self[t][k] == v for t, f in FIGURE_FIELDS.items() for k, v in f.items())

    def error_model(self) -> ErrorModel:
        """The bench's error model ([errors.<name>] tables, `core.error_model`)."""
        return ErrorModel.from_bench(self)

    def apparatus(self) -> Apparatus:
        """The true apparatus: balls of the four mounts, ranges, block (SPEC 3)."""
        rc, sb = self.data["roll_cage"], self.data["source_block"]
        base = note_apparatus(tilt_mrad=rc["tilt_mrad"], ball_distance_mm=rc["ball_distance_mm"],
                              pivot_mount_mm=self.data["camera"]["lens"]["centre_mount_mm"],
                              pivot_z_global_mm=rc["pivot_z_global_mm"],
                              sources_xy_mm=np.array(sb["sources_xy_global_mm"]))
        return Apparatus(balls_global=base.balls_global,
                         ranges_z_mm=np.array(sb["ranges_z_global_mm"], float),
                         sources_xy_mm=np.array(sb["sources_xy_global_mm"], float),
                         source_rotation_mrad=float(sb["rotation_mrad"]),
                         source_ids=tuple(int(i) for i in sb["source_ids"]))


#: every error size from 0 (at least one image averaged) to its term's limit
RANGES.update({f"errors.{name}.{size}": (1 if size == "images_averaged" else 0, high)
               for (name, size), high in SIZE_LIMITS.items()})


def default_bench() -> Bench:
    """The note's bench (`virtual_bench/core/default_bench.toml`)."""
    text = resources.files("virtual_bench.core").joinpath("default_bench.toml").read_text()
    return bench_from_toml(text, source="default_bench.toml")


def load_bench(path: str) -> Bench:
    """Read and validate a bench TOML file. Raises BenchError naming file and field; a
    path that is no regular file (a folder, a FIFO that would wait for a writer, '') is
    refused before a byte is read (`core.reading.open_regular`)."""
    try:
        with open_regular(path, "rb") as f:  # a FIFO or a folder refused before a read
            text = f.read().decode("utf-8")
    except (NotRegularFile, FileNotFoundError) as e:
        what = "not a regular file" if isinstance(e, NotRegularFile) else "no such file"
        raise BenchError(f"{path or repr(path)}: cannot read: {what} (expected a bench TOML)"
                         ) from None
    except OSError as e:
        raise BenchError(f"{path}: cannot read: {e.strerror}") from None
    except UnicodeDecodeError:
        raise BenchError(f"{path}: not UTF-8 text: expected a TOML bench description") from None
    return bench_from_toml(text, source=str(path),
                           base_dir=os.path.dirname(os.path.abspath(path)))


def bench_from_toml(text: str, *, source: str, base_dir: str | None = None) -> Bench:
    """Parse and validate TOML text; fields left out take the default bench's values.
    base_dir: where relative file names (a height map) are found (default: the current
    folder)."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise BenchError(f"{source}: not valid TOML: {e}") from None
    except RecursionError:  # tomllib parses nested arrays and tables recursively
        raise BenchError(f"{source}: not a bench: arrays or tables nested too deeply") from None
    except ValueError as e:  # Python's own limit: an integer of over 4300 digits
        raise BenchError(f"{source}: not a bench: {str(e)[:80]}") from None
    return bench_from_dict(data, source=source, base_dir=base_dir)


def bench_from_dict(data: dict, *, source: str, base_dir: str | None = None) -> Bench:
    """Validate a nested dict against SCHEMA (missing fields: the default's). File names
    are made absolute (from base_dir, default the current folder) and the files read and
    checked, so that a bad file is named when the bench is loaded, not when it renders."""
    try:
        return _bench_from_dict(data, source=source, base_dir=base_dir)
    except RecursionError:  # a value nested past Python's stack (numpy's checks recurse)
        raise BenchError(f"{source}: not a bench: arrays or tables nested too deeply") from None


def _bench_from_dict(data: dict, *, source: str, base_dir: str | None) -> Bench:
    defaults = None if source == "default_bench.toml" else default_bench().data
    out: dict = {}
    for table, fields in SCHEMA.items():
        given = _table(data, table, source)
        fallback = _table(defaults, table, source) if defaults else {}
        unknown = sorted(set(given) - set(fields) - _subtables(table))
        if unknown:
            raise BenchError(f"{source}: [{table or 'top level'}] has unknown field "
                             f"{unknown[0]!r}; expected one of "
                             f"{', '.join(sorted(set(fields) | _subtables(table)))}")
        node = out
        for part in [p for p in table.split(".") if p]:
            node = node.setdefault(part, {})
        for key, (kind, shape) in fields.items():
            where = f"{table}.{key}" if table else key
            if key in given:
                node[key] = _check(given[key], kind, shape, where, source)
                if kind == PATH and node[key]:
                    node[key] = os.path.abspath(os.path.join(base_dir or os.getcwd(),
                                                             node[key]))
            elif key in fallback:
                node[key] = copy.deepcopy(fallback[key])
            else:
                raise BenchError(f"{source}: missing field {where}")
    _check_relations(out, source)
    return Bench(out, source)


def _subtables(table: str) -> set:
    n = len(table.split(".")) if table else 0
    return {t.split(".")[n] for t in SCHEMA if t.startswith(table) and t != table
            and len(t.split(".")) == n + 1 and (not table or t.startswith(table + "."))}


def _table(data, table, source) -> dict:
    node = data or {}
    for part in [p for p in table.split(".") if p]:
        node = node.get(part, {})
        if not isinstance(node, dict):
            raise BenchError(f"{source}: {table} must be a table, got {type(node).__name__}")
    return node


def _in_range(value, where: str, source: str) -> None:
    """BenchError naming the field for a number that is not finite or outside its range
    (RANGES, else +-GENERIC_LIMIT)."""
    lo, hi = RANGES.get(where, (-GENERIC_LIMIT, GENERIC_LIMIT))
    if not (_finite(value) and lo <= value <= hi):
        raise BenchError(f"{source}: {where} = {value!r}: expected a finite number from {lo:g} "
                         f"to {hi:g}")


def _finite(value) -> bool:
    """Whether a number is finite; TOML's integers have no bound, and one past a float's
    range (or numpy's int64) is not finite here, rather than an error of numpy's."""
    try:
        return bool(np.isfinite(float(value)))
    except OverflowError:
        return False


def _check(value, kind, shape, where, source):
    """value as kind with the given array shape, finite and in its range, or BenchError."""
    names = {float: "a number", int: "an integer", str: "a string", bool: "true or false",
             PATH: "a file name (a string; \"\" for none)"}
    if kind == ZERNIKE:
        return _check_zernike(value, where, source)
    if kind == PATH:
        if not isinstance(value, str):
            raise BenchError(f"{source}: {where} = {value!r}: expected {names[PATH]}")
        return value
    if shape is None:
        ok = (isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))) \
            or (kind is float and isinstance(value, int) and not isinstance(value, bool))
        if not ok:
            raise BenchError(f"{source}: {where} = {value!r}: expected {names[kind]}")
        if kind is str and (len(value) > 200 or not value.isprintable()):
            raise BenchError(f"{source}: {where} = {value[:40]!r}...: expected printable text "
                             "of at most 200 characters")
        if kind in (int, float):
            _in_range(value, where, source)
        value = kind(value)
        key = where.split(".")[-1]
        if key in POSITIVE and value <= 0:
            raise BenchError(f"{source}: {where} = {value!r}: expected a positive number")
        if key in FRACTIONS and not 0 <= value <= 1:
            raise BenchError(f"{source}: {where} = {value!r}: expected a number in [0, 1]")
        if key in NON_NEGATIVE and value < 0:
            raise BenchError(f"{source}: {where} = {value!r}: expected a number >= 0")
        return value
    arr = np.asarray(value, dtype=object)
    if arr.shape != shape or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                     for v in arr.ravel()):
        raise BenchError(f"{source}: {where} = {value!r}: expected an array of shape "
                         f"{list(shape)} of {'integers' if kind is int else 'numbers'}")
    for v in arr.ravel():
        _in_range(v, where, source)
    return np.asarray(value, dtype=kind).tolist()


def _check_zernike(value, where: str, source: str) -> dict:
    """A Zernike table {"Z<j>": waves} with Noll indices 1 .. ZERNIKE_MAX_J, or BenchError;
    returned with its keys in Noll order."""
    expect = (f"expected a table of Noll-indexed Zernike terms in waves, e.g. "
              f"{{Z6 = 0.5, Z8 = -0.2}} (Z1 .. Z{ZERNIKE_MAX_J})")
    if not isinstance(value, dict):
        raise BenchError(f"{source}: {where} = {value!r}: {expect}")
    out = {}
    for key, v in value.items():
        m = re.fullmatch(r"Z([0-9]+)", str(key))
        if not m or not 1 <= int(m.group(1)) <= ZERNIKE_MAX_J:
            raise BenchError(f"{source}: {where}.{key}: not a Zernike term: {expect}")
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not _finite(v):
            raise BenchError(f"{source}: {where}.{key} = {v!r}: expected a number (waves)")
        _in_range(v, f"{where}.{key}", source)
        out[int(m.group(1))] = float(v)
    return {f"Z{j}": out[j] for j in sorted(out)}


def _check_height_maps(d, source):
    """Each mirror's height map file read and checked against the mirror's size."""
    for k in (1, 2):
        m = d["camera"][f"mirror{k}"]
        if not m["height_map_file"]:
            continue
        where = f"camera.mirror{k}.height_map_file"
        try:
            heights = read_height_map(m["height_map_file"], where=where)
            check_covers(heights, m["height_map_spacing_mm"], m["half_size_mm"],
                         m["half_size_mm"], path=m["height_map_file"], where=where)
        except HeightMapError as e:
            raise BenchError(f"{source}: {e}") from None


def _check_relations(d, source):
    lens, stop, fold = d["camera"]["lens"], d["camera"]["stop"], d["camera"]["fold"]
    if lens["kind"] not in LENS_KINDS:
        raise BenchError(f"{source}: camera.lens.kind = {lens['kind']!r}: expected one of "
                         + ", ".join(LENS_KINDS))
    try:
        sensor_by_name(d["camera"]["sensor"])
    except ValueError as e:
        raise BenchError(f"{source}: camera.sensor: {e}") from None
    try:  # written as the database entries' device_id: one word the field's files hold
        check_word(d["camera"]["id"], "camera.id")
    except ValueError as e:
        raise BenchError(f"{source}: {e}") from None
    near, far = d["source_block"]["ranges_z_global_mm"]
    if not d["roll_cage"]["pivot_z_global_mm"] < near < far:
        raise BenchError(f"{source}: source_block.ranges_z_global_mm = {[near, far]}: expected "
                         "the near range before the far one, both beyond "
                         "roll_cage.pivot_z_global_mm")
    if len(set(d["source_block"]["source_ids"])) != 4:
        raise BenchError(f"{source}: source_block.source_ids: expected four distinct ids")
    if stop["diameter_mm"] / 2 + np.hypot(*stop["offset_mm"]) > lens["clear_radius_mm"]:
        raise BenchError(f"{source}: camera.stop: the stop (diameter_mm, offset_mm) must lie "
                         "within camera.lens.clear_radius_mm")
    if not 0 <= stop["distance_behind_lens_mm"] < fold["mirror1_distance_mm"]:
        raise BenchError(f"{source}: camera.stop.distance_behind_lens_mm: expected 0 <= it "
                         "< camera.fold.mirror1_distance_mm")
    if fold["ccd_path_mm"] <= fold["mirror1_distance_mm"] + fold["mirror_separation_mm"]:
        raise BenchError(f"{source}: camera.fold.ccd_path_mm: expected more than "
                         "mirror1_distance_mm + mirror_separation_mm")
    sb = d["source_block"]
    if sb["hole_large_diameter_mm"] < sb["hole_small_diameter_mm"]:
        raise BenchError(f"{source}: source_block.hole_large_diameter_mm: expected at least "
                         "hole_small_diameter_mm")
    led = d["source_block"]["led"]
    if led["opal_transmittance"] + led["opal_reflectance"] > 1:
        raise BenchError(f"{source}: source_block.led: opal_transmittance + opal_reflectance "
                         "must not exceed 1")
    if d["exposure"]["bits"] not in (8, 16):
        raise BenchError(f"{source}: exposure.bits = {d['exposure']['bits']}: expected 8 or 16")
    _check_height_maps(d, source)
