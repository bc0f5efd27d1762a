"""OBJ writer and reader: the exact text of the training and reconstruction files."""

import numpy as np
import pytest
import torch

from pipeline.meshio import obj_text, read_obj, write_obj

# A non-symmetric pair of triangles; float32 rounding shows in the sixth decimal.
VERTS = [
    [0.0, 0.0, 0.0],
    [1.0, -0.5, 0.1234567],
    [1.0 / 3.0, 2.0, -1e-7],
    [2.5, 1.0, 0.0],
]
FACES = [[0, 1, 2], [1, 3, 2]]
UV = [[0.0, 0.0], [0.5, 1.0], [0.25, 0.3333333], [1.0, 0.75]]

# What train.write_obj wrote for meanshape artifacts (float32 tensors).
PLAIN = (
    "v 0.000000 0.000000 0.000000\n"
    "v 1.000000 -0.500000 0.123457\n"
    "v 0.333333 2.000000 -0.000000\n"
    "v 2.500000 1.000000 0.000000\n"
    "f 1 2 3\n"
    "f 2 4 3\n"
)
# What reconstruct._obj_text wrote for mesh.obj (float64 numpy arrays, uv, material).
HEADER = (
    "# MCMR reconstruction (y up; vt: v = 0 at the bottom of texture.png)",
    "mtllib mesh.mtl",
    "usemtl material0",
)
TEXTURED = (
    "# MCMR reconstruction (y up; vt: v = 0 at the bottom of texture.png)\n"
    "mtllib mesh.mtl\n"
    "usemtl material0\n"
    "v 0.000000 0.000000 0.000000\n"
    "v 1.000000 -0.500000 0.123457\n"
    "v 0.333333 2.000000 -0.000000\n"
    "v 2.500000 1.000000 0.000000\n"
    "vt 0.000000 0.000000\n"
    "vt 0.500000 1.000000\n"
    "vt 0.250000 0.333333\n"
    "vt 1.000000 0.750000\n"
    "f 1/1 2/2 3/3\n"
    "f 2/2 4/4 3/3\n"
)


def test_plain_obj_text_of_float32_tensors(tmp_path):
    verts = torch.tensor(VERTS, dtype=torch.float32, requires_grad=True)
    faces = torch.tensor(FACES, dtype=torch.long)
    assert obj_text(verts, faces) == PLAIN
    path = write_obj(tmp_path / "m.obj", verts, faces)
    assert path == tmp_path / "m.obj" and path.read_bytes() == PLAIN.encode()


def test_textured_obj_text_of_float64_arrays(tmp_path):
    verts = np.asarray(VERTS, dtype=np.float64)
    faces = np.asarray(FACES, dtype=np.int64)
    uv = np.asarray(UV, dtype=np.float64)
    assert obj_text(verts, faces, uv, header=HEADER) == TEXTURED
    write_obj(tmp_path / "mesh.obj", verts, faces, uv, header=HEADER)
    assert (tmp_path / "mesh.obj").read_bytes() == TEXTURED.encode()


@pytest.mark.parametrize("text", [PLAIN, TEXTURED], ids=["plain", "textured"])
def test_read_obj_round_trip(tmp_path, text):
    (tmp_path / "m.obj").write_text(text)
    verts, faces = read_obj(tmp_path / "m.obj")
    assert verts.shape == (4, 3) and verts.dtype == torch.float32
    assert faces.dtype == torch.long and faces.tolist() == FACES
    expected = torch.tensor(VERTS, dtype=torch.float32)
    assert torch.allclose(verts, expected, atol=5e-7)
