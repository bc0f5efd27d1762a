# The stage graph. Every stage is a thin script in stages/ over the library in pipeline/.
# import -> import_masks -> preprocess -> train@<setting> -> evaluate@<setting> -> tables, figures
# -> report (reports/index.html)
# deps: the stage's script and every repository module it imports, transitively (a layer
# folder where the stage uses that layer), and nothing else; tests/test_dvc_graph.py checks
# them against the imports. params: exactly the keys the stage reads in params.yaml (where
# `python -m pipeline profile` writes a preset: no stage reads profiles.yaml); the
# tiny-graph test (tests/stages/test_repro_tiny.py) checks them against the keys each
# stage read. No output is persist and none is a plain `cache: false` out (DVC keeps no
# run cache for a stage with one) of a train or evaluate stage or of a data stage
# upstream of them, so DVC's run cache restores them (an undone edit retrains nothing).
vars:
  - mask_sets:
      p3d-pointrend: {dataset: p3d, masks: pointrend}
      p3d-maskrcnn: {dataset: p3d, masks: maskrcnn}
      cub-gt: {dataset: cub, masks: gt}

stages:
  import:
    foreach: [p3d, cub]
    do:
      cmd: python -m stages.import_data ${item}
      deps:
        - stages/import_data.py
        - stages/common.py
        - pipeline/atomic.py
        - pipeline/config.py
        - pipeline/data/boxes.py
        - pipeline/data/cub.py
        - pipeline/data/errors.py
        - pipeline/data/images.py
        - pipeline/data/importer.py
        - pipeline/data/manifest.py
        - pipeline/data/masks
        - pipeline/data/maskset.py
        - pipeline/data/matlab.py
        - pipeline/data/pascal3d.py
        - pipeline/data/rle.py
        - pipeline/data/schema.py
        - pipeline/data/synth
        - pipeline/geometry
        - pipeline/render
      params:
        - data.source
        - data.synth              # synthetic data only
        - data.on_bad_record      # real data only, as the three roots
        - data.real.cub_images
        - data.real.cub_annotations
        - data.real.pascal_root
      outs:
        - data/source/${item}

  import_masks:
    foreach: ${mask_sets}
    do:
      cmd: python -m stages.import_masks ${key}
      deps:
        - stages/import_masks.py
        - stages/common.py
        - pipeline/atomic.py
        - pipeline/config.py
        - pipeline/data/boxes.py
        - pipeline/data/errors.py
        - pipeline/data/images.py
        - pipeline/data/manifest.py
        - pipeline/data/masks
        - pipeline/data/maskset.py
        - pipeline/data/matlab.py
        - pipeline/data/rle.py
        - pipeline/data/schema.py
        - pipeline/settings.py
        - data/source/${item.dataset}
      params:
        - data.source
        - data.on_bad_record
        - data.real.pascal_masks  # real Pascal3D+ only: segmenter outputs, then
        - data.real.voc_root      # the ground-truth chain VOC > SBD > CMR
        - data.real.sbd_root
        - data.real.cmr_masks
      outs:
        - data/masks/${key}

  preprocess:
    foreach: ${mask_sets}
    do:
      cmd: python -m stages.preprocess ${key}
      deps:
        - stages/preprocess.py
        - stages/common.py
        - pipeline/atomic.py
        - pipeline/config.py
        - pipeline/data/boxes.py
        - pipeline/data/errors.py
        - pipeline/data/images.py
        - pipeline/data/manifest.py
        - pipeline/data/maskset.py
        - pipeline/data/preprocess.py
        - pipeline/data/rle.py
        - pipeline/data/samples.py
        - pipeline/data/schema.py
        - pipeline/data/shapes.py
        - pipeline/geometry
        - pipeline/settings.py
        - data/source/${item.dataset}
        - data/masks/${key}
      params: [preprocess.image_size, preprocess.pad_factor, data.on_bad_record]
      outs:
        - data/preprocessed/${key}
      plots:   # an image: `dvc plots show` draws it; a plot keeps the run cache on
        - reports/samples/${key}.png:   # the set's sample sheet, committed like figures
            cache: false

  train:
    foreach: ${settings}
    do:
      cmd: python -m stages.train ${key}
      deps:
        - stages/train.py
        - stages/launch.py
        - stages/common.py
        - pipeline/atomic.py
        - pipeline/checkpoint.py
        - pipeline/config.py
        - pipeline/data/errors.py
        - pipeline/data/loader.py
        - pipeline/data/manifest.py
        - pipeline/data/schema.py
        - pipeline/determinism.py
        - pipeline/distributed.py
        - pipeline/geometry
        - pipeline/losses.py
        - pipeline/meshio.py
        - pipeline/metrics
        - pipeline/model
        - pipeline/render
        - pipeline/scalars.py
        - pipeline/settings.py
        - pipeline/train.py
        - pipeline/train_artifacts.py
        - data/preprocessed/${item.dataset}-${item.masks}
      params:
        - settings.${key}     # every field (the descriptions are a section apart)
        - model
        - loss.${item.dataset}
        - loss.vgg_weights
        - loss.flip_predictions
        - train
        - preprocess.image_size
        - preprocess.jitter_factor
        - preprocess.flip_probability
      outs:   # not persist: run-cached; a crash resumes from .scratch/train/ (stages/train.py)
        - models/${key}
      plots:
        - reports/plots/${key}.json:
            cache: false
            x: epoch

  evaluate:
    foreach: ${settings}
    do:
      cmd: python -m stages.evaluate ${key}
      deps:
        - stages/evaluate.py
        - stages/common.py
        - pipeline/atomic.py
        - pipeline/checkpoint.py
        - pipeline/config.py
        - pipeline/data/errors.py
        - pipeline/data/loader.py
        - pipeline/data/manifest.py
        - pipeline/data/schema.py
        - pipeline/data/shapes.py
        - pipeline/evaluate.py
        - pipeline/geometry
        - pipeline/metrics
        - pipeline/model
        - pipeline/render
        - pipeline/scalars.py
        - pipeline/settings.py
        - models/${key}
        - data/preprocessed/${item.dataset}-${item.masks}
      params:
        - settings.${key}.dataset
        - settings.${key}.classes
        - settings.${key}.masks
        - settings.${key}.pretrained
        - model.imagenet_weights  # pretrained_used in the metrics
        - loss.vgg_weights        # percept_enabled in the metrics
        - eval                    # the evaluation protocol, every key
        - train.cpu_threads
      outs:
        - reports/eval/${key}
      metrics:
        - reports/metrics/${key}.json:
            cache: false

  perf:   # measurements (latency, memory): the one output that differs between runs
    cmd: python -m stages.perf
    deps:
      - stages/perf.py
      - stages/common.py
      - pipeline/atomic.py
      - pipeline/checkpoint.py
      - pipeline/config.py
      - pipeline/geometry
      - pipeline/model
      - pipeline/perf.py
      - pipeline/settings.py
      - models/auto4_n4   # PERF_SETTING in pipeline/settings.py
    params: [perf.latency_repeats, train.cpu_threads]
    metrics:
      - reports/perf.json:
          cache: false

  tables:
    cmd: python -m stages.tables
    deps:
      - stages/tables.py
      - stages/common.py
      - pipeline/atomic.py
      - pipeline/config.py
      - pipeline/reports.py
      - pipeline/settings.py
      - pipeline/tables
      - reports/metrics
      - reports/perf.json
    params: [profile, settings, loss.p3d, loss.cub, loss.vgg_weights,
             model.imagenet_weights, data.source]
    outs:
      - reports/tables:
          cache: false
      - reports/README.md:
          cache: false

  figures:
    cmd: python -m stages.figures
    deps:
      - stages/figures.py
      - stages/common.py
      - pipeline/atomic.py
      - pipeline/config.py
      - pipeline/figures.py
      - pipeline/geometry
      - pipeline/meshio.py
      - pipeline/render
      - pipeline/settings.py
      - pipeline/tables
      - pipeline/reports.py
      - reports/eval
      - models
    params: [settings]
    outs:
      - reports/figures:
          cache: false

  report:
    cmd: python -m stages.report
    deps:
      - stages/report.py
      - stages/common.py
      - pipeline/atomic.py
      - pipeline/checkpoint.py
      - pipeline/config.py
      - pipeline/data/boxes.py
      - pipeline/data/errors.py
      - pipeline/data/images.py
      - pipeline/geometry
      - pipeline/meshio.py
      - pipeline/model
      - pipeline/reconstruct.py
      - pipeline/render
      - pipeline/reports.py
      - pipeline/settings.py
      - pipeline/tables
      - reports/metrics
      - reports/perf.json
      - reports/plots
      - reports/figures
      - reports/samples
      - reports/eval
      - models
    params: [profile, settings, descriptions, loss.p3d, loss.cub, loss.vgg_weights,
             model.imagenet_weights, data.source]
    outs:
      - reports/index.html:
          cache: false

# Training curves for `dvc plots show` / `dvc plots diff`, one chart per paper table and
# metric, its settings overlaid (a *_scratch twin trains nothing without ImageNet weights).
plots:
  - table2_p3d_iou3d, total loss:
      x: epoch
      y:
        reports/plots/aeroplane_n8.json: train/total
        reports/plots/car_n10.json: train/total
        reports/plots/aerocar_n2_maskrcnn.json: train/total
  - table2_p3d_iou3d, val mask IoU:
      x: epoch
      y:
        reports/plots/aeroplane_n8.json: val/mask_iou
        reports/plots/car_n10.json: val/mask_iou
        reports/plots/aerocar_n2_maskrcnn.json: val/mask_iou
  - table2_p3d_iou3d, val selection accuracy:
      x: epoch
      y:
        reports/plots/aeroplane_n8.json: val/selection_acc
        reports/plots/car_n10.json: val/selection_acc
        reports/plots/aerocar_n2_maskrcnn.json: val/selection_acc
  - table3_cub, total loss:
      x: epoch
      y:
        reports/plots/cub_n1.json: train/total
        reports/plots/cub_n14.json: train/total
  - table3_cub, val mask IoU:
      x: epoch
      y:
        reports/plots/cub_n1.json: val/mask_iou
        reports/plots/cub_n14.json: val/mask_iou
  - table3_cub, val selection accuracy:
      x: epoch
      y:
        reports/plots/cub_n14.json: val/selection_acc
  - table4_meanshapes, total loss:
      x: epoch
      y:
        reports/plots/aerocar_n1.json: train/total
        reports/plots/aerocar_n2.json: train/total
        reports/plots/auto4_n1.json: train/total
        reports/plots/auto4_n4.json: train/total
        reports/plots/all12_n1.json: train/total
        reports/plots/all12_n12.json: train/total
  - table4_meanshapes, val mask IoU:
      x: epoch
      y:
        reports/plots/aerocar_n1.json: val/mask_iou
        reports/plots/aerocar_n2.json: val/mask_iou
        reports/plots/auto4_n1.json: val/mask_iou
        reports/plots/auto4_n4.json: val/mask_iou
        reports/plots/all12_n1.json: val/mask_iou
        reports/plots/all12_n12.json: val/mask_iou
  - table4_meanshapes, val selection accuracy:
      x: epoch
      y:
        reports/plots/aerocar_n2.json: val/selection_acc
        reports/plots/auto4_n4.json: val/selection_acc
        reports/plots/all12_n12.json: val/selection_acc
  - table5_subdivision, total loss:
      x: epoch
      y:
        reports/plots/auto4_n4_l3.json: train/total
        reports/plots/auto4_n4_l4.json: train/total
        reports/plots/auto4_n4.json: train/total
  - table5_subdivision, val mask IoU:
      x: epoch
      y:
        reports/plots/auto4_n4_l3.json: val/mask_iou
        reports/plots/auto4_n4_l4.json: val/mask_iou
        reports/plots/auto4_n4.json: val/mask_iou
  - table5_subdivision, val selection accuracy:
      x: epoch
      y:
        reports/plots/auto4_n4_l3.json: val/selection_acc
        reports/plots/auto4_n4_l4.json: val/selection_acc
        reports/plots/auto4_n4.json: val/selection_acc
  - supp_masks, total loss:
      x: epoch
      y:
        reports/plots/aerocar_n2_maskrcnn.json: train/total
        reports/plots/aerocar_n2.json: train/total
        reports/plots/auto4_n4_maskrcnn.json: train/total
        reports/plots/auto4_n4.json: train/total
  - supp_masks, val mask IoU:
      x: epoch
      y:
        reports/plots/aerocar_n2_maskrcnn.json: val/mask_iou
        reports/plots/aerocar_n2.json: val/mask_iou
        reports/plots/auto4_n4_maskrcnn.json: val/mask_iou
        reports/plots/auto4_n4.json: val/mask_iou
  - supp_masks, val selection accuracy:
      x: epoch
      y:
        reports/plots/aerocar_n2_maskrcnn.json: val/selection_acc
        reports/plots/aerocar_n2.json: val/selection_acc
        reports/plots/auto4_n4_maskrcnn.json: val/selection_acc
        reports/plots/auto4_n4.json: val/selection_acc
  - supp_pretrain_p3d, total loss:
      x: epoch
      y:
        reports/plots/aerocar_n2.json: train/total
        reports/plots/auto4_n4.json: train/total
  - supp_pretrain_p3d, val mask IoU:
      x: epoch
      y:
        reports/plots/aerocar_n2.json: val/mask_iou
        reports/plots/auto4_n4.json: val/mask_iou
  - supp_pretrain_p3d, val selection accuracy:
      x: epoch
      y:
        reports/plots/aerocar_n2.json: val/selection_acc
        reports/plots/auto4_n4.json: val/selection_acc
  - supp_pretrain_cub, total loss:
      x: epoch
      y:
        reports/plots/cub_n14.json: train/total
  - supp_pretrain_cub, val mask IoU:
      x: epoch
      y:
        reports/plots/cub_n14.json: val/mask_iou
  - supp_pretrain_cub, val selection accuracy:
      x: epoch
      y:
        reports/plots/cub_n14.json: val/selection_acc
  - supp_cub_meanshapes, total loss:
      x: epoch
      y:
        reports/plots/cub_n1.json: train/total
        reports/plots/cub_n10.json: train/total
        reports/plots/cub_n14.json: train/total
        reports/plots/cub_n18.json: train/total
  - supp_cub_meanshapes, val mask IoU:
      x: epoch
      y:
        reports/plots/cub_n1.json: val/mask_iou
        reports/plots/cub_n10.json: val/mask_iou
        reports/plots/cub_n14.json: val/mask_iou
        reports/plots/cub_n18.json: val/mask_iou
  - supp_cub_meanshapes, val selection accuracy:
      x: epoch
      y:
        reports/plots/cub_n10.json: val/selection_acc
        reports/plots/cub_n14.json: val/selection_acc
        reports/plots/cub_n18.json: val/selection_acc
  - supp_classification, total loss:
      x: epoch
      y:
        reports/plots/aerocar_n2.json: train/total
        reports/plots/auto4_n4.json: train/total
        reports/plots/all12_n12.json: train/total
  - supp_classification, val mask IoU:
      x: epoch
      y:
        reports/plots/aerocar_n2.json: val/mask_iou
        reports/plots/auto4_n4.json: val/mask_iou
        reports/plots/all12_n12.json: val/mask_iou
  - supp_classification, val selection accuracy:
      x: epoch
      y:
        reports/plots/aerocar_n2.json: val/selection_acc
        reports/plots/auto4_n4.json: val/selection_acc
        reports/plots/all12_n12.json: val/selection_acc
