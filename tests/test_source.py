"""The source model (scenes.source): the opal glass as named, the centred LED's map."""
import numpy as np
import pytest

from scenes.pupil import radiance_centroid_mm
from virtual_bench.core.bench import default_bench


def _opal_radiance(bsdf, side, mi):
    """Radiance leaving the opal (a disk at z = 0) lit from behind by a Lambertian lamp of
    radiance 1 (radius 10 at z = -1), seen from the front (transmitted) or from behind
    (reflected), over the irradiance / pi the lamp gives: the opal's T or R (by hand:
    E = pi L a^2 / (a^2 + d^2))."""
    T = mi.ScalarTransform4f
    z = 0.5 if side == "front" else -0.5
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "path", "max_depth": 8, "rr_depth": 1000},
        "opal": {"type": "disk", "to_world": T().scale([20, 20, 1]), "bsdf": bsdf},
        "lamp": {"type": "disk", "to_world": T().translate([0, 0, -1]) @ T().scale([10, 10, 1]),
                 "emitter": {"type": "area", "radiance": {"type": "spectrum", "value": 1.0}},
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "spectrum", "value": 0.0}}},
        "sensor": {"type": "orthographic", "to_world": T().look_at(
            origin=[0, 0, z], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([0.2, 0.2, 1]),
            "film": {"type": "hdrfilm", "width": 8, "height": 8, "rfilter": {"type": "box"},
                     "pixel_format": "luminance"},
            "sampler": {"type": "independent", "sample_count": 2048}}})
    return float(np.asarray(mi.render(scene, seed=1)).mean()) / (100 / 101)


@pytest.mark.parametrize("t,r", [(0.4, 0.0), (0.4, 0.5), (0.7, 0.2)])
def test_opal_transmits_and_reflects_as_named(t, r, mitsuba_variant):
    import mitsuba as mi
    from scenes.source import opal_bsdf
    bsdf = opal_bsdf(t, r)
    assert abs(_opal_radiance(bsdf, "front", mi) - t) < 0.01
    assert abs(_opal_radiance(bsdf, "back", mi) - r) < 0.01


def test_a_centred_led_gives_a_symmetric_map_with_the_dies_fall_off(mitsuba_variant):
    """Exactly symmetric (its light's centroid is the hole's centre), and brighter in
    front of the die: a small Lambertian die d behind the opal lights it as
    (d^2 / (d^2 + r^2))^2 (by hand), which the camera sees straight through the hole."""
    from scenes.source import SourceModel
    bench = default_bench()
    m = SourceModel(bench)
    assert m.is_trivial()
    L = m.radiance_map(spp=64, seed=3)
    assert np.abs(radiance_centroid_mm(L, 1.0)).max() < 1e-12
    d = bench["source_block.led"]["distance_behind_opal_mm"]
    r = np.array([0.0, 0.3, 0.6, 0.8])
    law = (d * d / (d * d + r * r)) ** 2
    got = L(r, np.zeros_like(r)) / L(np.zeros(1), np.zeros(1))
    assert np.abs(got - law).max() < 0.05, (got, law)
    assert np.allclose(L(0.5 * np.cos([0, 1, 2]), 0.5 * np.sin([0, 1, 2])), L(0.5, 0.0))
