"""tools.compare_metrics: equal values counted, differences and missing files named."""

import json

from tools.compare_metrics import compare


def test_timing_skipped_and_differences_named(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    (a / "s.json").write_text(
        json.dumps({"iou": 0.5, "eval_seconds": 3, "x": {"y": 1}})
    )
    (b / "s.json").write_text(
        json.dumps({"iou": 0.5, "eval_seconds": 9, "x": {"y": 2}})
    )
    (a / "t.json").write_text("{}")
    same, diffs = compare(a, b)
    assert same == 1
    assert diffs == ["s.json x.y: 1 -> 2", f"t.json: missing in {b}"]
