"""Mask import driver: arguments, the ground-truth precedence chain, its meta."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from pipeline.data.errors import DataError
from pipeline.data.masks import gt_mask_chain, import_masks
from pipeline.data.maskset import MaskSet
from tests.conftest import repo_params
from tests.data.masks._scenes import (
    H,
    W,
    coco_collection,
    gt_scene,
    make_collection,
    rect,
    write_sbd_inst,
)


def test_bad_arguments(tmp_path):
    col = coco_collection(tmp_path)
    with pytest.raises(DataError, match="field fmt: unknown mask format 'tiff'"):
        import_masks(col, "pointrend", "tiff", tmp_path, tmp_path / "out")
    with pytest.raises(DataError, match="field source: unknown mask source 'sam'"):
        import_masks(col, "sam", "png", tmp_path, tmp_path / "out")
    with pytest.raises(DataError, match="mask folder does not exist"):
        import_masks(col, "gt", "png", tmp_path / "nope", tmp_path / "out")
    col2 = make_collection(
        tmp_path / "col2",
        [{"id": "t1", "image": "x", "bbox": (1, 1, 5, 5), "category": "thing"}],
    )
    with pytest.raises(
        DataError,
        match=r"record 't1': field category: 'thing' is not a PASCAL VOC class",
    ):
        import_masks(col2, "gt", "voc", tmp_path, tmp_path / "out")


def test_fallback_precedence_and_meta(tmp_path):
    from scipy.ndimage import binary_dilation

    col, chain, segm, st, seg2 = gt_scene(tmp_path)
    out = tmp_path / "out"
    meta = import_masks(col, "pointrend", "png", segm, out, chain=chain)
    voc_mask = binary_dilation(rect(6, 6, 18, 18), np.ones((3, 3), bool))
    expected = {
        f"car_pascal_{st[0]}_1": ("voc", voc_mask),  # VOC beats SBD and CMR
        f"car_pascal_{st[1]}_1": ("hariharan", seg2 == 1),  # no VOC file
        f"car_pascal_{st[2]}_1": ("cmr", rect(6, 6, 16, 16)),
        f"car_pascal_{st[3]}_1": ("pointrend", rect(4, 5, 19, 19)),  # train: segmenter
        f"car_pascal_{st[1]}_2": ("hariharan", seg2 == 2),  # test with GT
    }
    masks = MaskSet(out)
    for oid, (_, m) in expected.items():
        np.testing.assert_array_equal(masks.read(oid), m)
    assert masks.ids() == sorted(expected)
    assert meta["won"] == {"voc": 1, "hariharan": 2, "cmr": 1, "pointrend": 1}
    assert meta["mask_sources"] == {k: v[0] for k, v in expected.items()}
    assert meta["written"] == 5 and meta["objects"] == 7
    assert meta["dropped_ids"] == {
        "empty_mask": [f"car_pascal_{st[4]}_1"],  # train, segmenter mask empty
        "no_gt_mask_for_test": [f"car_pascal_{st[3]}_2"],  # its segmenter mask unused
    }
    assert meta["missed"] == {
        "voc": {"no_voc_segmentation": 6},
        "hariharan": {"no_sbd_segmentation": 4},
        "cmr": {"no_cmr_polygon": 3},
        "pointrend": {"empty_mask": 1},
    }
    assert meta["match_stats"] == {"cmr": {"cmr_by_rec_id": 1}}
    on_disk = json.loads((out / "meta.json").read_text())
    assert on_disk["won"] == meta["won"] and on_disk["dropped"] == {
        "empty_mask": 1,
        "no_gt_mask_for_test": 1,
    }
    assert [c["fmt"] for c in on_disk["chain"]] == ["voc", "hariharan", "cmr"]
    # without a segmenter, train objects without GT are dropped too
    meta = import_masks(col, "gt", None, None, tmp_path / "out2", chain=chain)
    assert meta["won"] == {"voc": 1, "hariharan": 2, "cmr": 1}
    assert meta["dropped"] == {"no_gt_mask": 2, "no_gt_mask_for_test": 1}


def test_fallback_bad_records_and_arguments(tmp_path):
    col, chain, segm, st, _ = gt_scene(tmp_path)
    write_sbd_inst(chain[1][1] / "inst" / f"{st[3]}.mat", np.zeros((H - 1, W)), [])
    with pytest.raises(
        DataError,
        match=rf"inst/{st[3]}\.mat: record 'car_pascal_{st[3]}_1': field "
        r"GTinst\.Segmentation: mask is 40x29",
    ):
        import_masks(col, "pointrend", "png", segm, tmp_path / "o", chain=chain)
    assert not (tmp_path / "o").exists()
    meta = import_masks(
        col, "pointrend", "png", segm, tmp_path / "o", chain=chain, on_bad_record="skip"
    )
    # a bad record skips the object; the segmenter is not used in its place
    assert meta["skipped_ids"] == [f"car_pascal_{st[3]}_1", f"car_pascal_{st[3]}_2"]
    assert meta["won"] == {"voc": 1, "hariharan": 2, "cmr": 1, "pointrend": 0}
    with pytest.raises(
        DataError, match=r"field chain\[1\]: mask format 'voc' appears twice"
    ):
        import_masks(col, "gt", None, None, tmp_path / "o", chain=[chain[0], chain[0]])
    with pytest.raises(DataError, match=r"field chain\[0\]: not a VOC2012 folder"):
        import_masks(col, "gt", None, None, tmp_path / "o", chain=[("voc", segm)])
    with pytest.raises(DataError, match=r"field masks_dir: mask folder does not exist"):
        import_masks(
            col, "pointrend", "png", tmp_path / "nope", tmp_path / "o", chain=chain
        )


def test_gt_mask_chain_from_params(tmp_path):
    assert gt_mask_chain(repo_params().data.real) == []
    _, chain, segm, _, _ = gt_scene(tmp_path)
    voc, sbd, cmr = (str(d) for _, d in chain)
    got = gt_mask_chain(replace(repo_params().data.real, cmr_masks=cmr, voc_root=voc))
    assert got == [("voc", chain[0][1]), ("cmr", chain[2][1])]  # VOC > SBD > CMR
    assert [
        f for f, _ in gt_mask_chain(replace(repo_params().data.real, sbd_root=sbd))
    ] == ["hariharan"]
    with pytest.raises(
        DataError, match=r"/missing: field data\.real\.voc_root: folder does not exist"
    ):
        gt_mask_chain(
            replace(repo_params().data.real, voc_root=str(tmp_path / "missing"))
        )
    with pytest.raises(
        DataError, match=r"pointrend: field data\.real\.sbd_root: neither SBD's inst/"
    ):
        gt_mask_chain(replace(repo_params().data.real, sbd_root=str(segm)))
    with pytest.raises(
        DataError, match=r"field data\.real\.cmr_masks: no <class>\.mat"
    ):
        gt_mask_chain(replace(repo_params().data.real, cmr_masks=str(segm)))


def test_one_input_is_the_chain_less_case(tmp_path):
    """Without a chain the one input serves every split and meta has no ``won``."""
    col, chain, segm, st, _ = gt_scene(tmp_path)
    meta = import_masks(
        col, "pointrend", "png", segm, tmp_path / "out", on_bad_record="skip"
    )
    # the test object takes the segmenter's mask: no ground truth to prefer
    written = [f"car_pascal_{st[3]}_1", f"car_pascal_{st[3]}_2"]
    assert MaskSet(tmp_path / "out").ids() == written
    assert meta["fmt"] == "png" and meta["masks_dir"] == str(segm)
    assert "won" not in meta and "chain" not in meta
    assert meta["dropped_ids"] == {"empty_mask": [f"car_pascal_{st[4]}_1"]}
    # a missing PNG of the one input is a bad record (in a chain: a miss)
    assert meta["skipped"] == {"missing_mask": 4} and len(meta["skipped_ids"]) == 4
    with pytest.raises(DataError, match="field masks_dir: give fmt and masks_dir"):
        import_masks(col, "gt", None, None, tmp_path / "o")
    with pytest.raises(DataError, match="field masks_dir: give fmt and masks_dir"):
        import_masks(col, "gt", "png", None, tmp_path / "o", chain=chain)


def test_masks_dir_checked_alike_with_and_without_a_chain(tmp_path):
    col, chain, segm, _, _ = gt_scene(tmp_path)
    for ch in ((), chain):
        with pytest.raises(DataError, match=r"field masks_dir: neither SBD's inst/"):
            import_masks(col, "pointrend", "hariharan", segm, tmp_path / "o", chain=ch)
        with pytest.raises(DataError, match=r"field masks_dir: mask folder does not"):
            import_masks(
                col, "pointrend", "png", col / "nope", tmp_path / "o", chain=ch
            )
