"""The packed ground-truth meshes of a preprocessed split (pipeline/data/shapes.py)."""

import json

import numpy as np
import pytest
import torch

from pipeline.data.errors import DataError
from pipeline.data.preprocess import preprocess
from pipeline.data.shapes import SHAPES_FILE, load_shapes, pack_shapes
from tests.data.test_preprocess import default_objects, make_collection


def _mesh(col, sid, n):
    (col / "shapes").mkdir(parents=True, exist_ok=True)
    verts = np.arange(3 * n, dtype=np.float32).reshape(n, 3) + len(sid)
    faces = np.array([[0, 1, 2], [n - 1, 0, 1]], np.int64)
    np.savez(col / "shapes" / f"{sid}.npz", verts=verts, faces=faces)
    return verts, faces


def test_pack_and_load_round_trip_same_bytes(tmp_path):
    col = tmp_path / "col"
    want = {"b": _mesh(col, "b", 4), "a": _mesh(col, "a", 5)}
    out1, out2 = tmp_path / "1.npz", tmp_path / "2.npz"
    assert pack_shapes(col, ["b", "", "a", "b"], out1) == 2
    pack_shapes(col, ["a", "b"], out2)
    assert out1.read_bytes() == out2.read_bytes()  # fixed member timestamps
    (tmp_path / "split").mkdir()
    out1.rename(tmp_path / "split" / SHAPES_FILE)
    with np.load(tmp_path / "split" / SHAPES_FILE) as z:
        assert z["ids"].tolist() == ["a", "b"]
        assert z["verts_offsets"].tolist() == [0, 5, 9]
    got = load_shapes(tmp_path / "split", ["b", "a", ""])
    for sid, (verts, faces) in want.items():
        assert got[sid][0].dtype == torch.float32 and got[sid][1].dtype == torch.long
        assert np.array_equal(got[sid][0].numpy(), verts)
        assert np.array_equal(got[sid][1].numpy(), faces)
    with pytest.raises(DataError, match=r"shapes\.npz: record c: field ids"):
        load_shapes(tmp_path / "split", ["c"])


def test_no_shapes_packs_an_empty_file(tmp_path):
    (tmp_path / "split").mkdir()
    assert (
        pack_shapes(tmp_path / "col", ["", ""], tmp_path / "split" / SHAPES_FILE) == 0
    )
    assert load_shapes(tmp_path / "split", [""]) == {}


def test_bad_input_names_the_file_and_shape(tmp_path):
    col = tmp_path / "col"
    with pytest.raises(DataError, match=r"shapes/x\.npz: record x: field shape_id"):
        pack_shapes(col, ["x"], tmp_path / "o.npz")
    (col / "shapes").mkdir(parents=True)
    np.savez(col / "shapes" / "y.npz", verts=np.zeros((4, 2)), faces=np.zeros((1, 3)))
    with pytest.raises(DataError, match=r"y\.npz: record y: field verts/faces"):
        pack_shapes(col, ["y"], tmp_path / "o.npz")
    with pytest.raises(DataError, match="rerun preprocess"):
        load_shapes(tmp_path, ["y"])


@pytest.mark.parametrize("content", [b"PK\x03\x04 truncated", b"", b"not a zip"])
def test_a_corrupt_npz_is_a_data_error_naming_the_file(tmp_path, content):
    col = tmp_path / "col"
    (col / "shapes").mkdir(parents=True)
    (col / "shapes" / "z.npz").write_bytes(content)
    with pytest.raises(
        DataError, match=r"z\.npz: record z: field verts/faces: unreadable"
    ):
        pack_shapes(col, ["z"], tmp_path / "o.npz")
    (tmp_path / "split").mkdir()
    (tmp_path / "split" / SHAPES_FILE).write_bytes(content)
    with pytest.raises(
        DataError, match=r"shapes\.npz: field ids/verts/faces: unreadable"
    ):
        load_shapes(tmp_path / "split", ["z"])


def test_preprocess_packs_each_splits_shapes(tmp_path):
    objs = default_objects()  # splits: train x3, val, test x2
    for i, o in enumerate(objs):
        o["shape_id"] = f"s{i % 2}" if o["split"] == "test" else ""
    col = make_collection(tmp_path / "col", objs)
    want = {sid: _mesh(col, sid, 4) for sid in ("s0", "s1")}
    preprocess(col, col / "masks" / "gt", tmp_path / "pre", 32, 0.05, progress=False)
    test = tmp_path / "pre" / "test"
    meta = json.loads((test / "meta.json").read_text())
    assert meta["shapes"] == 2 and meta["collection_source"] == "real"
    got = load_shapes(test, ["s0", "s1"])
    assert np.array_equal(got["s1"][0].numpy(), want["s1"][0])
    assert (
        json.loads((tmp_path / "pre" / "train" / "meta.json").read_text())["shapes"]
        == 0
    )
    (col / "shapes" / "s1.npz").unlink()
    with pytest.raises(DataError, match=r"s1\.npz: record s1: field shape_id"):
        preprocess(
            col, col / "masks" / "gt", tmp_path / "pre2", 32, 0.05, progress=False
        )
    assert not (tmp_path / "pre2" / "train").exists()  # nothing written half
    (col / "meta.json").unlink()
    with pytest.raises(DataError, match=r"col/meta\.json: missing file"):
        preprocess(
            col, col / "masks" / "gt", tmp_path / "pre3", 32, 0.05, progress=False
        )
