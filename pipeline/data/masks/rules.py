"""Choosing the mask of an annotated object among candidate instances.

The rules of the official ``preprocess_masks_*.py``:

- with keypoints (``keypoints.json`` of the collection, at least 2 inside the
  image): the **union** of the instances of the object's class that contain at
  least ``num_kps // 2`` of its in-image keypoints (visibility ignored, as official);
- without keypoints (our synthetic data, or fewer than 2 in the image): the single
  instance whose mask bounding box has the highest IoU with the annotated box,
  accepted if that IoU is > 0.5 (our rule; the official code always has keypoints);
- only detections with ``score >= score_threshold`` (0.5, the official detector
  threshold) are considered; no instance -> the object is dropped (``no_instance``),
  an empty mask -> dropped (``empty_mask``): the official loaders skip both.
- VOC (official ``preprocess_VOC_masks.py``): only clean (not truncated / occluded /
  difficult) objects; an instance of the right class is accepted if, after a 3x3,
  2-iteration dilation, at least 95 % of its area lies inside the annotated box and
  its (dilated) area exceeds 20 % of the box area; among the accepted the one with the
  smallest area outside the box wins; the saved mask is the instance dilated once
  (3x3) to cover VOC's void boundary.
- SBD and CMR (official ``preprocess_VOC_hariharan_masks.py`` /
  ``preprocess_VOC_cmr_masks.py``): the same containment rule on the undilated
  instances (:func:`contained_instance`), the winner saved as is; SBD, like VOC,
  only for clean objects.
"""

from __future__ import annotations

import numpy as np

from pipeline.data.boxes import box_iou, box_pixels, mask_bbox


def choose_instance(
    instances: list[np.ndarray],
    bbox,
    keypoints: np.ndarray | None = None,
    iou_threshold: float = 0.5,
) -> np.ndarray | None:
    """The mask of one annotated object from candidate instances of its class.

    Args:
        instances: list of (H, W) bool instance masks (already class- and score-filtered).
        bbox: (x0, y0, x1, y1) continuous annotated box.
        keypoints: (K, 2+) float continuous (u, v[, vis]) keypoints, or None.
        iou_threshold: minimum box IoU of the bbox rule (strictly greater).

    Returns:
        (H, W) bool, or None when no instance qualifies.
    """
    if not instances:
        return None
    h, w = instances[0].shape
    if keypoints is not None and len(keypoints):
        kp = np.asarray(keypoints, dtype=np.float64)[:, :2]
        inside = (kp[:, 0] > 0) & (kp[:, 0] < w) & (kp[:, 1] > 0) & (kp[:, 1] < h)
        kp = kp[inside]
        if len(kp) >= 2:  # the official rule; with 0-1 keypoints num_kps // 2 == 0
            cols = np.floor(kp[:, 0]).astype(int)
            rows = np.floor(kp[:, 1]).astype(int)
            need = len(kp) // 2
            chosen = [m for m in instances if int(m[rows, cols].sum()) >= need]
            if not chosen:
                return None
            return np.logical_or.reduce(chosen)
    best, best_iou = None, iou_threshold
    for m in instances:
        mb = mask_bbox(m)
        if mb is None:
            continue
        iou = box_iou(mb, bbox)
        if iou > best_iou:
            best, best_iou = m, iou
    return best


def contained_instance(instances: list[np.ndarray], bbox) -> int | None:
    """The official bbox-containment rule of the ground-truth mask sources.

    An instance is accepted if at least 95 % of its area lies inside the annotated
    box and its area exceeds 20 % of the box area; among the accepted, the one with
    the smallest area outside the box wins (the first on ties). Official
    ``preprocess_VOC_masks.py`` (on dilated instances),
    ``preprocess_VOC_hariharan_masks.py`` and ``preprocess_VOC_cmr_masks.py`` (no
    dilation).

    Args:
        instances: list of (H, W) bool candidate masks of the object's class.
        bbox: (x0, y0, x1, y1) continuous annotated box; a pixel is inside when its
            centre is.

    Returns:
        The index of the winner in ``instances``, or None when none is accepted.
    """
    if not instances:
        return None
    h, w = instances[0].shape
    in_box = box_pixels(bbox, h, w)
    box_area = max((bbox[2] - bbox[0]) * (bbox[3] - bbox[1]), 1e-9)
    best, best_out = None, None
    for i, m in enumerate(instances):
        total = int(m.sum())
        inside = int((m & in_box).sum())
        if inside < 0.95 * total or total <= 0.2 * box_area:
            continue
        outside = total - inside
        if best_out is None or outside < best_out:
            best, best_out = i, outside
    return best


def voc_object_mask(
    seg_object: np.ndarray, seg_class: np.ndarray, class_index: int, bbox
) -> np.ndarray | None:
    """The official VOC ``SegmentationObject`` acceptance rule (module docstring).

    Args:
        seg_object: (H, W) int palette indices, instance ids (0 background, 255 void).
        seg_class: (H, W) int palette indices, VOC class ids.
        class_index: the VOC class id of the object.
        bbox: (x0, y0, x1, y1) continuous annotated box.

    Returns:
        (H, W) bool (dilated once), or None if no instance is accepted.
    """
    from scipy.ndimage import binary_dilation

    k3 = np.ones((3, 3), bool)
    insts, dilated = [], []
    for k in np.unique(seg_object):
        if k == 0 or k == 255:
            continue
        inst = seg_object == k
        cls = seg_class[inst]
        cls = cls[(cls != 0) & (cls != 255)]
        if cls.size == 0 or np.bincount(cls).argmax() != class_index:
            continue
        insts.append(inst)
        # the acceptance test runs on the instance dilated twice (official)
        dilated.append(binary_dilation(inst, structure=k3, iterations=2))
    best = contained_instance(dilated, bbox)
    if best is None:
        return None
    return binary_dilation(insts[best], structure=k3, iterations=1)
