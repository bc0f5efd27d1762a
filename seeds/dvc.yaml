# The seed replicas (params.yaml `seeds:`): the settings the paper's claims compare, trained
# again with train.seed + k, and the claims decided over the seeds. A plain `dvc repro` (the
# root dvc.yaml) leaves this pipeline out; `make repro-seeds` (= `dvc repro seeds/dvc.yaml`)
# runs it, and with it whatever of the root pipeline it needs (data, the settings' own
# runs). Paths are relative to the repository root (wdir: ..); outputs live under seeds/,
# so no stage of the root pipeline depends on them. The train and evaluate stages are the
# root ones (same scripts, same deps; tests/test_dvc_graph.py checks both files).
vars:
  - ../params.yaml

stages:
  train:
    foreach: ${seeds}
    do:
      wdir: ..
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
      params:   # the setting it trains (every field) and its own seed index
        - settings.${item.replica_of}
        - seeds.${key}.replica_of
        - seeds.${key}.seed
        - model
        - loss.${item.dataset}
        - loss.vgg_weights
        - loss.flip_predictions
        - train
        - preprocess.image_size
        - preprocess.jitter_factor
        - preprocess.flip_probability
      outs:
        - seeds/models/${key}   # not persist: run-cached (stages/train.py)
      plots:
        - seeds/plots/${key}.json:
            cache: false
            x: epoch

  evaluate:
    foreach: ${seeds}
    do:
      wdir: ..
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
        - seeds/models/${key}
        - data/preprocessed/${item.dataset}-${item.masks}
      params:
        - settings.${item.replica_of}.dataset
        - settings.${item.replica_of}.classes
        - settings.${item.replica_of}.masks
        - settings.${item.replica_of}.pretrained
        - seeds.${key}.replica_of  # seed group and seed in the metrics
        - seeds.${key}.seed
        - model.imagenet_weights  # pretrained_used in the metrics
        - loss.vgg_weights        # percept_enabled in the metrics
        - eval                    # the evaluation protocol, every key
        - train.cpu_threads
      outs:
        - seeds/eval/${key}
      metrics:
        - seeds/metrics/${key}.json:
            cache: false

  claims:
    wdir: ..
    cmd: python -m stages.claims
    deps:
      - stages/claims.py
      - stages/common.py
      - pipeline/atomic.py
      - pipeline/config.py
      - pipeline/settings.py
      - pipeline/tables
      - reports/metrics
      - seeds/metrics
    params: [profile, settings, seeds]
    outs:
      - seeds/tables:
          cache: false
      - seeds/README.md:
          cache: false
