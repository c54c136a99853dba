"""The virtual bench rendered: Mitsuba 3 scenes of a BCAM's optics and the source block.

Order of calls: `Optics.from_bench(bench)` (the prescription as geometry) ->
`BenchRenderer(bench)` (loads the Mitsuba scene once, renders the source model's radiance
map) -> `renderer.spot(...)` (the fast centroid of one source's light, and its irradiance
over a region of interest) or `renderer.image(...)` (a counts image after the sensor
model). `trace_reference` is the independent float64 truth for the same rays.

Modules: optics (prescription), meshes (trimesh surfaces), rays (bundles from a hole),
reference (numpy tracer), mitsuba_optics (forward tracing), mitsuba_ccd (the CCD as a
Mitsuba sensor, backward), source (LED, opal glass, hole), sensor_model, render.
Modelled: geometric optics with Fresnel transmission, figured mirrors, the source's
radiance. Not modelled: diffraction (Airy radius ~5 px), polarisation, the LED's
bandwidth and the glass's dispersion, ghost reflections, the CCD's pixel response.
"""
from .optics import Optics
from .rays import Hole, gradient_radiance, source_rays, uniform_radiance
from .reference import centroid_um, trace_reference
from .render import SOURCES, TRACERS, BenchRenderer, SpotRender

__all__ = ["Optics", "Hole", "gradient_radiance", "source_rays", "uniform_radiance",
           "centroid_um", "trace_reference", "BenchRenderer", "SpotRender", "TRACERS",
           "SOURCES"]
