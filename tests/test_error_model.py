"""The bench's error model: its terms in the bench file, the CLI's switches, the set-up's
placements and what they do to the geometry."""
import numpy as np
import pytest

from virtual_bench.core.bench import BenchError, bench_from_toml, default_bench
from virtual_bench.core.error_model import NAMES, ORIGINS, TERMS, ErrorModelError
from virtual_bench.core.frames import Transform
from virtual_bench.core.placements import N_VECTOR, Placements, placement_sigmas


def test_every_term_has_an_origin_a_basis_and_the_default_bench_sets_it():
    model = default_bench().error_model()
    assert set(model.sizes) == set(NAMES)
    for t in TERMS:
        assert t.origin in ORIGINS and t.basis and t.what
        assert set(model.sizes[t.name]) == set(t.sizes)
    assert model.on == frozenset(NAMES)  # the default bench: the note's situation


@pytest.mark.parametrize("text,on", [
    ("none", set()), ("none,cmm", {"cmm"}), ("all,-cmm", set(NAMES) - {"cmm"}),
    ("-mirror_figure", set(NAMES) - {"mirror_figure"}), ("none,cmm,-cmm,spot_noise",
                                                         {"spot_noise"}),
])
def test_switches_read_left_to_right(text, on):
    assert default_bench().error_model().with_switches(text).on == on


def test_an_unknown_term_is_named_with_the_valid_ones():
    with pytest.raises(ErrorModelError, match=r"'cage'.*expected one of all, none, spot_noise"):
        default_bench().error_model().with_switches("none,cage")


def test_a_term_off_has_size_zero_and_the_bench_file_sets_sizes():
    b = bench_from_toml("[errors.block_range]\nsigma_mm = 0.5\n[errors.cmm]\non = false\n",
                        source="b.toml")
    m = b.error_model()
    assert m.size("block_range", "sigma_mm") == 0.5 and m.size("cmm", "accuracy_mm") == 0
    assert m.sizes["cmm"]["accuracy_mm"] == 0.0076  # kept, only switched off
    with pytest.raises(ErrorModelError, match="no size 'sigma'"):
        m.size("block_range", "sigma")


@pytest.mark.parametrize("toml,needle", [
    ("[errors.block_range]\nsigma_mm = -1\n", "errors.block_range.sigma_mm = -1: expected a "
                                              "finite number from 0 to 10"),
    ("[errors.freiburg_spot_noise]\nimages_averaged = 0\n", "from 1 to 100"),
    # past a term's limit: refused when read, not after the images are rendered
    ("[errors.block_rotation]\nsigma_mrad = 1e5\n", "sigma_mrad = 100000.0: expected a "
                                                     "finite number from 0 to 10"),
    ("[errors.cmm]\naccuracy_mm = 0.5\n", "accuracy_mm = 0.5: expected a finite number from 0 to 0.1"),
    ("[errors.freiburg_spot_noise]\nimages_averaged = 100000\n", "from 1 to 100"),
    # TOML's integers have no bound, and its arrays nest as deep as one writes them
    ("[errors.cmm]\naccuracy_mm = 1180591620717411303424\n", "accuracy_mm = "
     "1180591620717411303424: expected a finite number"),
    ("[errors.cmm]\naccuracy_mm = " + "1" + "0" * 400 + "\n", "expected a finite number"),
    ("[errors.cmm]\naccuracy_mm = " + "[" * 2000 + "]" * 2000 + "\n", "nested too deeply"),
    ("[errors.cmm]\naccuracy_mm = 1" + "0" * 5000 + "\n", "not a bench: Exceeds the limit"),
    ("[errors.freiburg_spot_noise]\nimages_averaged = 2.5\n", "expected an integer"),
    ("[errors.block_range]\nsigma = 1\n",
     "unknown field 'sigma'; expected one of on, sigma_far_mm, sigma_mm"),
    ("[errors.cage]\non = true\n", "unknown field 'cage'"),
])
def test_bad_error_tables_are_named(toml, needle):
    with pytest.raises(BenchError, match="b.toml: .*" + needle.replace("(", r"\(")
                       .replace(")", r"\)").replace(".", r"\.")):
        bench_from_toml(toml, source="b.toml")


def test_every_limit_names_a_size_and_holds_the_default():
    """SIZE_LIMITS names every size that TERMS has and no other (the bench's ranges check
    the sizes through it alone), and the default bench's sizes lie within them (the
    default never meets its own limit)."""
    from virtual_bench.core.error_model import BY_NAME, SIZE_LIMITS, TERMS
    assert set(SIZE_LIMITS) == {(t.name, f) for t in TERMS for f in t.sizes}
    sizes = default_bench().error_model().sizes
    for (name, size), high in SIZE_LIMITS.items():
        assert size in BY_NAME[name].sizes
        assert 0 <= sizes[name][size] < high


def test_switching_a_term_leaves_the_others_draws():
    model = default_bench().error_model()
    a = Placements.draw(model, np.random.default_rng(3))
    b = Placements.draw(model.switched(camera_seating=False, block_range=False),
                        np.random.default_rng(3))
    assert not np.any(b.seating) and not np.any(b.block[:, 2])
    assert np.array_equal(a.cage, b.cage) and np.array_equal(a.block[:, 3], b.block[:, 3])
    assert np.array_equal(Placements.from_vector(a.vector()).vector(), a.vector())
    off = Placements.draw(model.only(None), np.random.default_rng(3))
    assert off.is_zero() and not np.any(placement_sigmas(model.only(None)))
    assert placement_sigmas(model).shape == (N_VECTOR,)


def test_placements_move_the_frames_and_the_block_as_stated():
    app = default_bench().apparatus()
    p = Placements.none()
    T = p.T_global_mount(app, 2, 1)
    assert np.allclose(T.R, app.T_global_mount(2).R) and np.allclose(T.t, app.T_global_mount(2).t)
    cage = np.zeros((2, 4, 6))
    cage[1, 2] = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]  # 1 mrad about mount z, far, 180 degrees
    moved = Placements(np.zeros(6), cage, np.zeros((2, 4))).T_global_mount(app, 2, 1)
    R = app.T_global_mount(2).R.T @ moved.R  # the rotation in the mount frame
    assert np.isclose(np.arctan2(R[1, 0], R[0, 0]), 1e-3)
    assert np.allclose(Placements(np.zeros(6), cage, np.zeros((2, 4))).T_global_mount(
        app, 2, 0).R, app.T_global_mount(2).R)  # the near range's set is not moved
    block = np.zeros((2, 4))
    block[0] = [0.1, -0.2, 0.3, 0.0]
    src = app.sources_global()[0]
    placed = Placements(np.zeros(6), np.zeros((2, 4, 6)), block).sources_global(src, 0)
    assert np.allclose(placed - src, [0.1, -0.2, 0.3])
    block[0] = [0.0, 0.0, 0.0, 2.0]  # 2 mrad about z: the centroid stays
    turned = Placements(np.zeros(6), np.zeros((2, 4, 6)), block).sources_global(src, 0)
    assert np.allclose(turned.mean(axis=0), src.mean(axis=0))
    d0, d1 = src[1, :2] - src[0, :2], turned[1, :2] - turned[0, :2]
    assert np.isclose(np.arctan2(d1[1], d1[0]) - np.arctan2(d0[1], d0[0]), 2e-3)
    assert isinstance(moved, Transform)


def test_the_block_ranges_near_and_far_sizes_draw_each_placement():
    """sigma_mm sets the near placement's range error, sigma_far_mm the far one's; equal
    sizes draw what one size drew (the same numbers), and each size reaches only its own
    placement and its sigma (placement_sigmas)."""
    from virtual_bench.core.placements import VECTOR
    b = bench_from_toml("[errors.block_range]\nsigma_mm = 0.2\nsigma_far_mm = 0.6\n",
                        source="b.toml")
    model, same = b.error_model(), default_bench().error_model()
    split = Placements.draw(model, np.random.default_rng(5)).block[:, 2]
    equal = Placements.draw(same, np.random.default_rng(5)).block[:, 2]
    assert np.allclose(split, equal / 0.30 * np.array([0.2, 0.6]), rtol=0, atol=1e-15)
    names = [name for name, n in VECTOR for _ in range(n)]
    sig = placement_sigmas(model)[[i for i, n in enumerate(names) if n == "block_range_mm"]]
    assert sig.tolist() == [0.2, 0.6]
