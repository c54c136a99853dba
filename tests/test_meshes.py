"""The PLY the lab writes for Mitsuba, read back by hand: the header Mitsuba's `ply`
shape expects and every vertex, normal and face as given."""
import numpy as np

from scenes.meshes import Mesh, ply_bytes


def test_a_ply_reads_back_as_the_mesh_it_was_made_from():
    v = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.25], [0.0, 2.0, -1.0], [1.0, 1.0, 1.0]])
    n = np.tile([0.0, 0.0, 1.0], (4, 1))
    f = np.array([[0, 1, 2], [1, 3, 2]])
    data = ply_bytes(Mesh(v, f, n))
    head, body = data.split(b"end_header\n", 1)
    lines = head.decode("ascii").splitlines()
    assert lines[:2] == ["ply", "format binary_little_endian 1.0"]
    assert "element vertex 4" in lines and "element face 2" in lines
    assert "property list uchar int vertex_indices" in lines
    vert = np.frombuffer(body[:4 * 6 * 4], "<f4").reshape(4, 6)
    assert np.array_equal(vert[:, :3], v.astype(np.float32)) and np.array_equal(vert[:, 3:], n)
    face = np.frombuffer(body[4 * 6 * 4:], dtype=[("c", "u1"), ("i", "<i4", (3,))])
    assert len(body) == 4 * 6 * 4 + 2 * 13
    assert (face["c"] == 3).all() and np.array_equal(face["i"], f)
