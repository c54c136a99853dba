"""What a sweep is: the base bench, the swept fields and their values, the seeds, the error
switches, the analyses and the render settings; checked before anything is written.

Order of calls: `parse_set("camera.mirror1.sag_cylindrical_waves=0,1,2")` for each
`--set` -> (field, [values]); `parse_seeds("1-4,9")` -> [1, 2, 3, 4, 9];
`SweepSpec(bench_data, sets, mode, seeds, ...)` then `spec.check()` (every point's bench
built and validated, the error switches and the analyses checked: a `SweepError` names
the flag or field and what was expected); `spec.points()` -> [{field: value}] (a grid:
every combination, the first field slowest; a zip: the i-th value of each);
`spec.bench_of(point)` the point's validated bench; `spec.to_json()` is what `sweep.json`
holds, so that a resumed sweep can be recognised as the same one.
This module renders and fits nothing.
"""
from __future__ import annotations

import itertools
import math
import re
import tomllib
from dataclasses import dataclass, field

from virtual_bench.core.bench import (FIGURE_FIELDS, SCHEMA, ZERNIKE, BenchError,
                                      bench_from_dict)
from virtual_bench.core.error_model import ErrorModelError

#: The analyses of a session's images (`studies.reanalysis`): the field's threshold
#: centroids, the renderer's light centroids, the nine-constant truth's noise-free spots.
ANALYSES = ("field", "light", "model")
MODES = ("grid", "zip")
#: The most seeds, and the most tasks (points x seeds), of one sweep: each task is a whole
#: calibration, so more is a typo, refused before a list that size is built.
MAX_SEEDS = 10000
MAX_TASKS = 10000
SEED_MAX = 2**32 - 1  # as every seed of the lab (`lab.inputs`)
TRACERS = ("mitsuba", "mitsuba-ccd", "reference")
SOURCES = ("model", "uniform")


class SweepError(ValueError):
    """Bad sweep input: one line naming the flag or field and what was expected."""


def _split_top(text: str) -> list[str]:
    """text split at the commas outside brackets and braces ("[0,1],[1,0]" -> two)."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [p.strip() for p in out]


def field_kind(path: str):
    """(kind, shape) of a bench field by its dotted path, or SweepError naming it."""
    table, _, key = path.rpartition(".")
    if not key or table not in SCHEMA or key not in SCHEMA[table]:
        if table in SCHEMA and SCHEMA[table]:
            raise SweepError(f"--set {path}: unknown field; [{table or 'top level'}] has "
                             + ", ".join(sorted(SCHEMA[table])))
        if table in SCHEMA:  # a table of tables ([errors]): its own tables' fields
            subs = sorted(t for t in SCHEMA if t.startswith(f"{table}.") and SCHEMA[t])
            raise SweepError(f"--set {path}: not a field: [{table}] holds tables; expected "
                             f"one of their fields, e.g. {subs[0]}.{next(iter(SCHEMA[subs[0]]))}")
        raise SweepError(f"--set {path}: unknown field: expected TABLE.KEY of the bench "
                         "file, e.g. camera.mirror1.sag_cylindrical_waves")
    return SCHEMA[table][key]


def _value(path: str, text: str, kind, shape):
    """One value of a swept field, as the bench file would give it."""
    if not text:
        raise SweepError(f"--set {path}: an empty value: expected V1,V2,...")
    if kind is str and not text.startswith('"'):
        return text
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except RecursionError:  # tomllib parses nested arrays and tables recursively
        raise SweepError(f"--set {path}: value {text[:40]!r}...: arrays or tables nested "
                         "too deeply") from None
    except tomllib.TOMLDecodeError:
        what = {float: "a number", int: "an integer", bool: "true or false",
                ZERNIKE: "a table like {Z6 = 0.5}"}.get(kind, "a TOML value")
        if shape is not None:
            what = f"an array like [0.0, 1.0] of shape {list(shape)}"
        raise SweepError(f"--set {path}: value {text!r} is not {what}") from None
    except ValueError as e:  # Python's own limit: an integer of over 4300 digits
        raise SweepError(f"--set {path}: value {text[:40]!r}...: {str(e)[:80]}") from None


def parse_set(text: str) -> tuple[str, list]:
    """`FIELD=V1,V2,...` -> (FIELD, [values]); the values typed as the field's kind
    (TOML syntax: numbers, true/false, [arrays], {Z6 = 0.5}); SweepError otherwise."""
    path, eq, values = text.partition("=")
    path = path.strip()
    if not eq or not path:
        raise SweepError(f"--set {text!r}: expected FIELD=V1,V2,... e.g. "
                         "camera.mirror1.sag_cylindrical_waves=0,1,2")
    kind, shape = field_kind(path)
    return path, [_value(path, v, kind, shape) for v in _split_top(values)]


def parse_seeds(text: str) -> list[int]:
    """`1-8`, `1,3,5` or `1-4,9` -> the seeds in that order (each once, >= 0)."""
    out: list[int] = []
    for part in [p.strip() for p in str(text).split(",")]:
        m = re.fullmatch(r"([0-9]{1,12})(?:-([0-9]{1,12}))?", part)  # ASCII digits only
        if not m or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise SweepError(f"--seeds {text}: expected seeds >= 0 like 1-8, 1,3,5 or "
                             "1-4,9 (a range runs upwards)")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi > SEED_MAX or len(out) + hi - lo + 1 > MAX_SEEDS:
            raise SweepError(f"--seeds {text[:60]}: expected at most {MAX_SEEDS} seeds from "
                             f"0 to {SEED_MAX}")
        out += list(range(lo, hi + 1))
    if len(set(out)) != len(out):
        raise SweepError(f"--seeds {text}: a seed is given twice")
    return out


def parse_analyses(text: str) -> list[str]:
    """`field,light,model` (any of ANALYSES, each once) -> the list."""
    out = [w.strip() for w in str(text).split(",") if w.strip()]
    bad = [w for w in out if w not in ANALYSES]
    if bad or not out or len(set(out)) != len(out):
        raise SweepError(f"--analyses {text}: expected a comma list of "
                         f"{', '.join(ANALYSES)}, each once")
    return out


def _set_path(data: dict, path: str, value) -> None:
    node = data
    *tables, key = path.split(".")
    for t in tables:
        node = node.setdefault(t, {})
    node[key] = value


@dataclass(frozen=True)
class SweepSpec:
    """One sweep: the base bench (its TOML tables as loaded: every field present), the
    swept fields [(path, [values])] in the order given, grid or zip, the seeds, the
    error switches (the CLI's `--errors`, applied to each point's bench), the analyses,
    and the render settings of every session."""

    bench_data: dict
    sets: list = field(default_factory=list)
    mode: str = "grid"
    seeds: list = field(default_factory=lambda: [1])
    errors: str = ""
    analyses: list = field(default_factory=lambda: list(ANALYSES))
    spp: int = 16
    tracer: str = "mitsuba"
    source: str = "model"
    diffraction: bool = True
    freiburg: bool = True
    bench_source: str = "<default>"

    def points(self) -> list[dict]:
        """[{path: value}] of every point, in the sweep's order (no fields: one point)."""
        names = [p for p, _ in self.sets]
        lists = [v for _, v in self.sets]
        if self.mode == "zip":
            return [dict(zip(names, vs)) for vs in zip(*lists)] if lists else [{}]
        return [dict(zip(names, vs)) for vs in itertools.product(*lists)]

    def bench_of(self, point: dict):
        """The point's validated bench (BenchError naming the field otherwise)."""
        import copy
        data = copy.deepcopy(self.bench_data)
        for path, value in point.items():
            _set_path(data, path, value)
        return bench_from_dict(data, source=f"{self.bench_source} with "
                               + ", ".join(f"{p}={v!r}" for p, v in point.items()))

    def check(self) -> "SweepSpec":
        """Every input checked (SweepError with one line); returns self."""
        if self.mode not in MODES:
            raise SweepError(f"mode {self.mode!r}: expected grid or zip")
        names = [p for p, _ in self.sets]
        if len(set(names)) != len(names):
            raise SweepError(f"--set {names[0]}: a field is set twice; give its values once")
        if self.mode == "zip" and len({len(v) for _, v in self.sets}) > 1:
            raise SweepError("--zip: every --set needs as many values ("
                             + ", ".join(f"{p}: {len(v)}" for p, v in self.sets) + ")")
        if not self.seeds:
            raise SweepError("--seeds: expected at least one seed")
        points = len(self.sets[0][1]) if self.mode == "zip" and self.sets else \
            math.prod(len(v) for _, v in self.sets) if self.sets else 1
        if points * len(self.seeds) > MAX_TASKS:
            raise SweepError(f"--set/--seeds: {points} points x {len(self.seeds)} seeds: "
                             f"expected at most {MAX_TASKS} calibrations in one sweep")
        parse_analyses(",".join(self.analyses))
        if self.spp < 1:
            raise SweepError(f"--spp {self.spp}: expected >= 1")
        if self.tracer not in TRACERS:
            raise SweepError(f"--tracer {self.tracer}: expected one of {', '.join(TRACERS)}")
        if self.source not in SOURCES:
            raise SweepError(f"--source {self.source}: expected one of {', '.join(SOURCES)}")
        sizes = {p for p, _ in self.sets if p.startswith("errors.") and p.count(".") == 2
                 and not p.endswith(".on")}  # an error term's swept sizes
        for point in self.points():
            try:
                bench = self.bench_of(point)
            except BenchError as e:
                where = next((p for p in point if p in str(e)), None)
                raise SweepError(f"--set {where}: {e}" if where else str(e)) from None
            try:
                model = self.error_model(bench)
            except ErrorModelError as e:
                raise SweepError(f"--errors {self.errors}: {e}") from None
            figure = [p for p in point if p.rpartition(".")[2]
                      in FIGURE_FIELDS.get(p.rpartition(".")[0], {})]
            if figure and not model.is_on("mirror_figure"):
                raise SweepError(f"--set {figure[0]}: a figure field, but the error term "
                                 "mirror_figure is off (--errors): every point's surfaces "
                                 "would be flat; switch it on")
            sizes -= {p for p in sizes if model.is_on(p.split(".")[1])}
        if sizes:
            p = sorted(sizes)[0]
            raise SweepError(f"--set {p}: a size of the error term {p.split('.')[1]}, which is "
                             "off at every point (--errors or its bench's on = false): every "
                             "point would be the same; switch it on")
        return self

    def error_model(self, bench):
        """The point's error model: its bench's, with the sweep's switches."""
        model = bench.error_model()
        return model.with_switches(self.errors) if self.errors else model

    def settings(self) -> dict:
        """The settings every row of the table carries."""
        return {"errors": self.errors or "bench", "spp": self.spp, "tracer": self.tracer,
                "source": self.source, "diffraction": self.diffraction,
                "freiburg": self.freiburg, "bench": str(self.bench_data.get("name", ""))}

    def to_json(self) -> dict:
        return {"bench": self.bench_data, "bench_source": self.bench_source,
                "sets": [[p, list(v)] for p, v in self.sets], "mode": self.mode,
                "seeds": list(self.seeds), "errors": self.errors,
                "analyses": list(self.analyses), "spp": self.spp, "tracer": self.tracer,
                "source": self.source, "diffraction": self.diffraction,
                "freiburg": self.freiburg}

    @classmethod
    def from_json(cls, d: dict) -> "SweepSpec":
        return cls(d["bench"], [(p, list(v)) for p, v in d["sets"]], d["mode"],
                   list(d["seeds"]), d["errors"], list(d["analyses"]), int(d["spp"]),
                   d["tracer"], d["source"], bool(d["diffraction"]), bool(d["freiburg"]),
                   d.get("bench_source", "<default>"))

    def same_work(self, other: "SweepSpec") -> str | None:
        """None when other asks for the same sessions as self (the analyses may differ:
        they are re-run on the stored images); else the first setting that differs."""
        a, b = self.to_json(), other.to_json()
        for key in a:
            if key not in ("analyses", "bench_source") and a[key] != b[key]:
                return key
        return None


def task_name(point_index: int, seed: int) -> str:
    """The folder of one point x seed under the sweep's points/."""
    return f"p{point_index:03d}_s{seed}"
