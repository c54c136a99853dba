"""The simulated camera's images rendered ahead on Dask workers, served in the plan's order.

Order of calls: `RenderAhead(client, bench, camera_options)`, the
`hardware.simulated.SimulatedCamera(bench, **camera_options)` of the workers (and of this
process, where it is needed: the truth, a shot not submitted); the acquisition
(`lab.acquire`) calls `prefetch(shots)` with the shots its session lacks, which submits
one task per image at once, then `take_image(shot=...)` for each shot in the plan's
order, which waits for that shot's task (a shot not submitted is rendered here). Each
worker builds the camera once per set of options (`worker_camera`, cached by a token of
them) and renders the image the camera here would: every image's seed comes from its shot
(`SimulatedCamera.image_seed`), never from which process or thread rendered it
(tests/test_render_ahead.py compares the pixels). `submit_freiburg(...)` observes the
Freiburg tests' sources on the workers the same way (`lab.accuracy.observe_source`), and
`submit_render_noise(...)` measures a setup's renders' own noise there
(`lab.accuracy.render_noise_um`).

It writes nothing and analyses nothing: the session writes each image as it comes, and a
killed run loses only images not yet written (a resumed one submits what it lacks).
"""
from __future__ import annotations

from dask.base import tokenize

from virtual_bench.core.bench import Bench

from .accuracy import observe_sources, render_noise_um

#: Dask priorities: the images the acquisition waits for first, then Freiburg's sources
#: (the error budget's clean data wait for them too), then a job's repeat (rendered while
#: its first calibration is analysed); the error budget's tasks (priority 0) come last.
IMAGE_PRIORITY = 20
FREIBURG_PRIORITY = 15
REPEAT_PRIORITY = 10
#: Freiburg sources per task: their rays are traced in one call, whose cost is mostly
#: its own (not its rays'), and 53 sources in 10 tasks still share 2 workers evenly
FREIBURG_GROUP = 6

_CAMERAS: dict = {}  # in a process: token -> SimulatedCamera
_BASES: dict = {}  # in a process: the renderers the cameras of one bench share
_CACHE_SIZE = 4  # a calibration's camera and its repeat's, with room for a second job


def camera_token(bench: Bench, options: dict) -> str:
    """A token naming the camera `SimulatedCamera(bench, **options)` (its images)."""
    return tokenize(bench.to_dict(), dict(options))


def _cached(cache: dict, key: str, make):
    """cache[key], made on first use; the oldest entry goes when _CACHE_SIZE are held."""
    if key not in cache:
        if len(cache) >= _CACHE_SIZE:
            cache.pop(next(iter(cache)))
        cache[key] = make()
    return cache[key]


def shared_camera(bench: Bench, options: dict):
    """`SimulatedCamera(bench, **options)`, its renderer's scene, source and kernels
    shared with the other set-ups' cameras of the same bench in this process (a
    calibration and its repeat): the same images as a camera of its own."""
    from hardware.simulated import SimulatedCamera  # deferred: Mitsuba loads with it
    from scenes.render import BenchRenderer
    what = {k: options.get(k) for k in ("tracer", "source", "apparatus", "diffraction")}
    base = _cached(_BASES, tokenize(bench.to_dict(), what), lambda: BenchRenderer(
        bench, **{k: v for k, v in what.items() if v is not None}))
    return SimulatedCamera(bench, **options, base=base)


def worker_camera(token: str, bench: Bench, options: dict):
    """In a worker: the camera of these options, built on first use (shared by every task
    of the same options there: its images, Freiburg's sources, the budget's rays)."""
    return _cached(_CAMERAS, token, lambda: shared_camera(bench, options))


def worker_renderer(token: str, bench: Bench, options: dict):
    """In a worker: the renderer of the camera these options name (built once)."""
    return worker_camera(token, bench, options).renderer


def _render(token: str, bench: Bench, options: dict, shot: dict):
    """One image on a worker (the keywords of `SimulatedCamera.take_image`)."""
    return worker_camera(token, bench, options).take_image(**shot)


def _observe(token: str, bench: Bench, options: dict, indices, points, kw: dict) -> list:
    """Freiburg sources' `observe_source` answers (spot, light centroid) on a worker, their
    rays traced together (`lab.accuracy.observe_sources`)."""
    return observe_sources(worker_camera(token, bench, options).renderer, indices, points,
                           **kw)


def _render_noise(token: str, bench: Bench, options: dict, points, kw: dict) -> float:
    """A Freiburg setup's `lab.accuracy.render_noise_um` on a worker."""
    return render_noise_um(worker_camera(token, bench, options).renderer, points, **kw)


class RenderAhead:
    """A simulated camera whose images are rendered on a Dask client's workers (module
    docstring): `SimulatedCamera(bench, **options)`; the same camera here is built when
    first needed (its renderer serves the truth, and any shot that was not submitted).
    priority: of its images' tasks."""

    def __init__(self, client, bench: Bench, options: dict, *,
                 priority: int = IMAGE_PRIORITY):
        self.client, self.bench, self.options = client, bench, dict(options)
        self.token = camera_token(bench, self.options)
        self.priority = priority
        self._local = None
        self._bench_f = None
        self._futures: dict = {}

    @property
    def local(self):
        """The camera here (built on first use)."""
        if self._local is None:
            self._local = shared_camera(self.bench, self.options)
        return self._local

    @property
    def renderer(self):
        return self.local.renderer

    def describe(self) -> dict:
        return self.local.describe()

    def _scattered(self):
        if self._bench_f is None:
            self._bench_f = self.client.scatter([self.bench, self.options], broadcast=True)
        return self._bench_f

    def prefetch(self, shots) -> None:
        """Submit every shot of shots (`lab.plan.Shot`) not yet submitted, in order; a
        shot submitted before and not among them (a resumed session has it) is
        cancelled."""
        names = {s.name for s in shots}
        for name in [n for n in self._futures if n not in names]:
            self._futures.pop(name)[1].cancel()
        if not shots:
            return
        bench_f, options_f = self._scattered()
        for s in shots:
            if s.name in self._futures:
                continue
            kw = {"shot": s.name, "orientation_deg": s.orientation_deg,
                  "range_name": s.range_name, "source_ids": [s.source_id],
                  "stage_mm": s.stage_mm}
            self._futures[s.name] = (kw, self.client.submit(
                _render, self.token, bench_f, options_f, kw, pure=False,
                priority=self.priority))

    def take_image(self, *, shot: str, **pose):
        """The shot's image: its task's result (the same pose asked), else rendered here."""
        if shot in self._futures:
            kw, future = self._futures.pop(shot)
            asked = {"shot": shot, "stage_mm": (0.0, 0.0), **pose}
            if all(_same(asked[k], kw[k]) for k in kw):
                return future.result()
            future.cancel()
        return self.local.take_image(shot=shot, **pose)

    def submit_freiburg(self, points, **kw) -> list:
        """Futures of `lab.accuracy.observe_source`'s answers for the points (index i,
        point), FREIBURG_GROUP points a task: each a list (`freiburg_answers` joins
        them). The answers do not depend on the grouping."""
        bench_f, options_f = self._scattered()
        starts = range(0, len(points), FREIBURG_GROUP)
        return [self.client.submit(_observe, self.token, bench_f, options_f,
                                   list(range(i, min(i + FREIBURG_GROUP, len(points)))),
                                   list(points[i:i + FREIBURG_GROUP]), kw,
                                   pure=False, priority=FREIBURG_PRIORITY)
                for i in starts]


    def submit_render_noise(self, points, **kw):
        """A future of `lab.accuracy.render_noise_um(renderer, points, **kw)` (a Freiburg
        setup's renders' own noise), at the Freiburg sources' priority."""
        bench_f, options_f = self._scattered()
        return self.client.submit(_render_noise, self.token, bench_f, options_f, list(points),
                                  kw, pure=False, priority=FREIBURG_PRIORITY)


def freiburg_answers(groups) -> list:
    """The answers of `submit_freiburg`'s tasks (their results), one per point."""
    return [answer for group in groups for answer in group]


def _same(a, b) -> bool:
    """Poses compare as numbers (a stage position may come as a list or a tuple)."""
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(float(x) == float(y) for x, y in zip(a, b))
    return a == b
