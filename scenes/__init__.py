"""The virtual bench rendered: Mitsuba 3 scenes of a BCAM's optics and the source block.

Order of calls: `Optics.from_bench(bench)` (the prescription as geometry) ->
`BenchRenderer(bench)` (loads the Mitsuba scene once, renders the source model's radiance
map) -> `renderer.spot(...)` (the fast centroid of one source's light, and its irradiance
over a region of interest) or `renderer.image(...)` (a counts image after the sensor
model). `trace_reference` is the independent float64 truth for the same rays.

`scenes.truth.truth_for_sources(optics, p_mount)` gives the camera's true nine constants
(both routes, with the model error).

Modules: optics (prescription), figure (surface figures), meshes (numpy triangle meshes, PLY),
rays (bundles from a hole), aim (rays through chosen stop points), reference (numpy
tracer), first_order and truth (the true constants), diffraction (the exit pupil's),
mitsuba_optics (forward tracing), mitsuba_ccd (the CCD as a Mitsuba sensor, backward),
source (LED, opal glass, hole), sensor_model (diffusion, fixed pattern, exposure),
render. Modelled: geometric optics with Fresnel transmission, figured, tilted and
decentred mirrors and filter faces, the source's radiance, scalar diffraction (image
renders), the LED's bandwidth in the diffraction, charge diffusion and the sensor's
fixed pattern. Not modelled: polarisation, the glass's dispersion, ghost reflections.
"""
from .optics import Optics
from .rays import Hole, gradient_radiance, source_rays, uniform_radiance
from .reference import centroid_um, trace_reference
from .render import SOURCES, TRACERS, BenchRenderer, SpotRender

__all__ = ["Optics", "Hole", "gradient_radiance", "source_rays", "uniform_radiance",
           "centroid_um", "trace_reference", "BenchRenderer", "SpotRender", "TRACERS",
           "SOURCES"]
