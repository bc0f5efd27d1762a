"""flat_numbers: the numbers of a nested dict under dotted keys."""

from pipeline.scalars import flat_numbers


def test_flat_numbers_keeps_numbers_only():
    d = {"loss": 1, "ok": True, "name": "x", "none": None, "list": [1.0], "iou": 0.5}
    assert flat_numbers(d) == {"loss": 1.0, "iou": 0.5}
    assert isinstance(flat_numbers(d)["loss"], float)


def test_flat_numbers_nests_with_dots_and_prefix():
    d = {"pose": {"azimuth": 2.0, "deep": {"x": 3}}, "fid": 4.0}
    assert flat_numbers(d, "test.") == {
        "test.pose.azimuth": 2.0,
        "test.pose.deep.x": 3.0,
        "test.fid": 4.0,
    }


def test_flat_numbers_nan():
    d = {"a": float("nan"), "b": 1.0, "c": {"d": float("nan")}}
    assert flat_numbers(d) == {"b": 1.0}
    kept = flat_numbers(d, keep_nan=True)
    assert set(kept) == {"a", "b", "c.d"} and kept["a"] != kept["a"]
