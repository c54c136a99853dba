"""The report's computed figure (the bearing-uncertainty map) against first-order truths
worked by hand, and the HTML report's self-containment."""
import numpy as np

from virtual_bench.core.camera import Camera
from virtual_bench.lab.figures import bearing_sigma_map
from virtual_bench.lab.report_html import write_html

CAMERA = Camera.from_constants([10, 17, -16, 0.2, -0.3, 154, 1.0, 0, 0], sensor_code=1)


def test_a_pivot_uncertainty_is_sigma_over_range_everywhere():
    """sigma(Px) = 1 mm, nothing else: every bearing to a source at 4.4 m moves 1 mm
    across, 1/4400 rad in x and nothing in y: rms per axis 1/4400/sqrt(2) rad."""
    cov = np.zeros((9, 9))
    cov[0, 0] = 1.0
    xy, sig = bearing_sigma_map(CAMERA, cov, range_mm=4400.0)
    assert xy.shape[:2] == sig.shape and np.isfinite(sig).all()
    assert np.allclose(sig, 1e6 / 4400 / np.sqrt(2), rtol=1e-6)


def test_an_axis_uncertainty_turns_every_bearing_by_its_angle():
    """sigma(tx) = 0.1 mrad: the CCD turns about the pivot, every bearing by ~0.1 mrad in
    x (to the axis's cos^2 over the field: < 1 %): rms per axis 100/sqrt(2) urad."""
    cov = np.zeros((9, 9))
    cov[3, 3] = 0.1 ** 2
    _, sig = bearing_sigma_map(CAMERA, cov)
    assert np.allclose(sig, 100 / np.sqrt(2), rtol=0.01)


def test_a_longer_range_shrinks_the_pivot_part_only():
    """sigma 10 um on Px, Py and 10 urad on tx, ty: per axis (10 um / R)^2 + (10 urad)^2."""
    cov = np.diag([1e-4, 1e-4, 0, 1e-4, 1e-4, 0, 0, 0, 0])
    for r in (2000.0, 16000.0):
        _, sig = bearing_sigma_map(CAMERA, cov, range_mm=r)
        assert np.allclose(sig, np.hypot(0.01 / r, 1e-5) * 1e6, rtol=0.01), r


def test_the_html_report_embeds_its_figures(tmp_path):
    (tmp_path / "figures").mkdir()
    png = b"\x89PNG\r\n\x1a\n" + b"0" * 20
    (tmp_path / "figures" / "a.png").write_bytes(png)
    md = "# Title\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n![a.png](figures/a.png)\n"
    page = open(write_html(str(tmp_path), md, title="Title")).read()
    assert "<table>" in page and "<td>2</td>" in page
    assert 'src="figures/' not in page and "data:image/png;base64," in page


def test_the_terminal_picture_puts_each_spot_where_it_is():
    """A hand-made image with a bright and a fainter spot: the brightest character where
    the bright one is, a middling one where the other is, blank elsewhere."""
    from virtual_bench.core.images import Image
    from virtual_bench.lab.picture import RAMP, picture_lines
    pix = np.full((245, 345), 25, np.uint8)  # row 0 is the header row, outside the area
    pix[61:66, 100:106] = 200
    pix[181:185, 300:305] = 110
    lines = picture_lines(Image(pix), width=69, height=61)  # 5 x 4 pixels a character
    body = [line[1:-1] for line in lines[1:-1]]
    assert len(body) == 61 and all(len(b) == 69 for b in body)
    assert body[15][20] == RAMP[-1] and body[45][60] == RAMP[round(85 / 175 * 9)]
    assert sum(c != " " for b in body for c in b) <= 6


def test_a_cell_holding_a_pipe_stays_one_cell_in_markdown_and_html(tmp_path):
    """|V - H| in a cell (the verdict's details, the closure's rows) must not split it:
    every row of the tables keeps the header's cells, and the HTML cell shows the pipes."""
    from virtual_bench.lab.report import _md_table
    from virtual_bench.lab.report_budget import _md
    for lines in (_md_table("t", ["a", "b"], [["|V - H| / sigma", 1]]),
                  _md("t", ["a", "b"], [["|analytic - global|", 2]])):
        table = [ln for ln in lines if ln.startswith("|")]
        cells = [len(ln.replace("\\|", "").split("|")) for ln in table]
        assert len(set(cells)) == 1, table
    page = open(write_html(str(tmp_path), "\n".join(lines), title="t")).read()
    assert "<td>|analytic - global|</td>" in page
