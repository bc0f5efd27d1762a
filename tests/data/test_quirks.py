"""The real releases' known quirks, written by the fixture generator:
the importers get through them under the default ``on_bad_record: error``, count each
case by reason in ``meta.json``, and keep real corruption an error naming file,
record and field."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import scipy.io as sio
from PIL import Image

from pipeline.__main__ import main
from pipeline.data.cub import import_cub
from pipeline.data.errors import DataError
from pipeline.data.fixtures import write_fixtures
from pipeline.data.images import open_image
from pipeline.data.masks import detect_mask_format, gt_mask_chain, import_masks
from pipeline.data.pascal3d import import_pascal3d, repair_box
from pipeline.data.preprocess import preprocess
from tests.conftest import repo_params

CLASSES = ["aeroplane", "car"]


@pytest.fixture(scope="module")
def odd(tmp_path_factory):
    """Aeroplane + car with every quirk, and the same fixture without quirks."""
    root = tmp_path_factory.mktemp("quirks")
    kw = {"datasets": ["pascal3d"], "classes": CLASSES}
    return write_fixtures(root / "odd", quirks="all", **kw), write_fixtures(
        root / "plain", **kw
    )


def test_pascal3d_quirks_import_under_error_and_are_counted(odd, tmp_path):
    """Before: the swapped box stopped the import (``bad_bbox``: empty box), the box
    past the edge too (``bbox_outside_image``), and coarse-only viewpoints with
    empty fine fields (``viewpoint.azimuth``: expected a scalar)."""
    paths, _ = odd
    meta = import_pascal3d(paths.pascal_root, CLASSES, "all", tmp_path / "col")
    assert meta["skipped"] == {}
    assert meta["quirks"] == {
        "bbox_clamped": 1, "bbox_swapped": 1, "cmyk_image": 1, "greyscale_image": 1,
    }  # fmt: skip
    assert meta["dropped"] == {
        "bbox_outside_image": 2,  # n02690373_190 (after the swap) and n02691156_39039
        "coarse_viewpoint_only": 1,
        "truncated_occluded_difficult": 2,  # one per class, by design
        "viewpoint_distance_zero": 1,
    }
    df = pd.read_parquet(tmp_path / "col" / "manifest.parquet").set_index("id")
    for oid, fate in paths.objects.items():
        assert (oid in df.index) == (not fate.startswith("dropped")), oid
    # the swapped box is the annotated box in order; the clamped one ends at the edge
    rec = sio.loadmat(
        paths.pascal_root / "Annotations" / "car_imagenet" / "n02814533_9001.mat",
        struct_as_record=False,
        squeeze_me=True,
    )["record"]
    x1, y1, x2, y2 = rec.objects.bbox
    assert x1 > x2
    r = df.loc["car_imagenet_n02814533_9001_1"]
    assert (r.bbox_x0, r.bbox_y0, r.bbox_x1, r.bbox_y1) == (x2 - 1, y1 - 1, x1, y2)
    assert df.loc["car_imagenet_n02814533_9002_1"].bbox_x1 == 200.0


@pytest.mark.parametrize(
    "box, size, want",
    [
        ((659, 326, 499, 331), (500, 333), (None, ("bbox_swapped",))),  # the release's
        ((401, 424, 1999, 1381), (500, 333), (None, ())),  # the release's
        ((30, 20, 10, 60), (200, 150), ((9.0, 19.0, 30.0, 60.0), ("bbox_swapped",))),
        (
            (150, 20, 225, 60),
            (200, 150),
            ((149.0, 19.0, 200.0, 60.0), ("bbox_clamped",)),
        ),
        ((150, 20, 260, 60), (200, 150), (None, ())),  # less than half inside
        ((1, 1, 200.5, 150), (200, 150), ((0.0, 0.0, 200.0, 150.0), ())),  # sub-pixel
    ],
)
def test_repair_box_swaps_clamps_or_rejects(box, size, want):
    assert repair_box(np.array(box, float), *size) == want


def _edit_viewpoint(mat, fn):
    d = sio.loadmat(mat, squeeze_me=False)
    obj = d["record"][0, 0]["objects"][0, 0]
    obj["viewpoint"] = fn(obj["viewpoint"])
    sio.savemat(mat, {"record": d["record"]})


def _without(vp, names):
    """A copy of a (1, 1) viewpoint struct without the given fields."""
    keep = [n for n in vp.dtype.names if n not in names]
    out = np.zeros((1, 1), dtype=[(n, object) for n in keep])
    for n in keep:
        out[n][0, 0] = vp[n][0, 0]
    return out


def test_a_viewpoint_without_fine_or_coarse_angles_stays_an_error(tmp_path):
    paths = write_fixtures(tmp_path / "fx", datasets=["pascal3d"], classes=CLASSES,
                           quirks=["coarse_viewpoint"])  # fmt: skip
    # the first class's coarse-only record (fine fields empty) is dropped, counted
    # above; without its coarse angles as well the viewpoint struct is corrupt
    mat = (
        paths.pascal_root / "Annotations" / "aeroplane_imagenet" / "n02690373_9004.mat"
    )
    _edit_viewpoint(mat, lambda vp: _without(vp, ("azimuth", "azimuth_coarse")))
    with pytest.raises(
        DataError,
        match=r"n02690373_9004\.mat: record objects\(1\): field viewpoint\.azimuth: "
        r"missing field",
    ) as exc:
        import_pascal3d(paths.pascal_root, CLASSES, "all", tmp_path / "col")
    assert exc.value.reason == "missing_field"


def test_greyscale_and_cmyk_jpegs_decode_to_the_painted_colours(odd, tmp_path):
    paths, plain = odd
    meta = import_pascal3d(paths.pascal_root, CLASSES, "all", tmp_path / "col")
    assert meta["quirks"]["greyscale_image"] == meta["quirks"]["cmyk_image"] == 1
    images = paths.pascal_root / "Images" / "aeroplane_imagenet"
    grey, cmyk = sorted(images.glob("*.JPEG"))[:2]
    assert Image.open(grey).mode == "L" and Image.open(cmyk).mode == "CMYK"
    for odd_file, mode in ((grey, "L"), (cmyk, "CMYK")):
        got = open_image(odd_file).convert("RGB")
        ref = open_image(plain.pascal_root / odd_file.relative_to(paths.pascal_root))
        want = np.asarray(ref.convert("L").convert("RGB") if mode == "L" else ref)
        # two JPEG encodings of one painting (an inverted CMYK decode is ~100 off)
        assert np.abs(np.asarray(got, float) - want).mean() < 10.0
    # and preprocessing crops them as RGB under on_bad_record: error
    seg = paths.pascal_masks / "pointrend"
    import_masks(tmp_path / "col", "pointrend", detect_mask_format(seg), seg,
                 tmp_path / "m")  # fmt: skip
    pre = preprocess(tmp_path / "col", tmp_path / "m", tmp_path / "pre", 32, 0.05,
                     progress=False)  # fmt: skip
    assert all(m["skipped"] == {} and m["dropped"] == {} for m in pre.values())


def test_cub_greyscale_jpeg_is_counted(tmp_path):
    paths = write_fixtures(tmp_path / "fx", datasets=["cub"], quirks=["greyscale_jpeg"])
    meta = import_cub(paths.cub_images, paths.cub_annotations, "all", tmp_path / "col")
    assert meta["quirks"] == {"attribute_lines_extra_fields": 1, "greyscale_image": 1}
    assert meta["total"] == 12 and meta["skipped"] == {}


def test_test_objects_without_a_gt_mask_are_dropped_not_fatal(tmp_path):
    """A GT mask source is given (VOC > SBD > CMR before the segmenter); a test object
    that none of them covers is dropped and counted, the graph goes on. (This held
    before this change too: a guard, not a fix.)"""
    paths = write_fixtures(
        tmp_path / "fx",
        datasets=["pascal3d"],
        classes=["car"],
        quirks=["test_without_gt"],
    )
    col = tmp_path / "col"
    import_pascal3d(paths.pascal_root, "car", "all", col)
    real = replace(repo_params().data.real, **paths.data_real())
    seg = paths.pascal_masks / "pointrend"
    meta = import_masks(col, "pointrend", "coco_rle", seg, tmp_path / "m",
                        chain=gt_mask_chain(real))  # fmt: skip
    lost = [k for k, v in paths.gt_masks.items() if v is None and "_pascal_" in k]
    assert meta["dropped"] == {"no_gt_mask_for_test": 1}
    assert meta["dropped_ids"] == {"no_gt_mask_for_test": lost}
    preprocess(col, tmp_path / "m", tmp_path / "pre", 32, 0.05, progress=False)
    test = pd.read_parquet(tmp_path / "pre" / "test" / "manifest.parquet")
    want = sorted(k for k, v in paths.objects.items() if v == "test" and k not in lost)
    assert sorted(test.id) == want


def test_readme_import_commands_go_through_the_quirks(odd, tmp_path, capsys):
    paths, _ = odd
    rc = main([
        "import", "pascal3d", "--root", str(paths.pascal_root), "--classes", "car,aeroplane",
        "--masks", str(paths.pascal_masks), "--mask-source", "pointrend", "--split", "all",
        "--out", str(tmp_path / "p3d"),
    ])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    cub = write_fixtures(tmp_path / "cub", datasets=["cub"], quirks=["greyscale_jpeg"])
    rc = main([
        "import", "cub", "--images", str(cub.cub_images), "--annotations",
        str(cub.cub_annotations), "--split", "all", "--out", str(tmp_path / "c"),
    ])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
