# Presets for params.yaml. `python -m pipeline profile NAME` (or `make repro PROFILE=NAME`)
# writes a preset's values into params.yaml, where DVC records them and the stages read
# them; no stage depends on this file. `cpu` lists every key a preset sets (its values
# are the defaults the other presets leave as they are), so switching presets and back
# gives the same params.yaml. A preset scales sizes and schedules, never the graph.
cpu:     # the main job on a 2-core machine: synthetic benchmark, 64 px, 180 steps a setting
  data.source: synthetic
  data.synth.p3d_per_subtype: 24
  data.synth.cub_per_shape_type: 40
  data.synth.image_height: 192
  data.synth.image_width: 256
  preprocess.image_size: 64
  train.epochs: 10
  train.max_steps_per_epoch: 18
  train.batch_size: 16
  train.lr: 1.0e-3
  train.lr_after_subdivision: 1.0e-4
  train.meanshape_lr_scale: 10.0
  train.num_workers: 0
  train.deterministic: true
  train.artifacts_every_epochs: 2
  eval.qualitative_count: 6
  perf.latency_repeats: 20
tiny:    # CI smoke: the whole graph on a tiny subset, a step per epoch
  data.synth.p3d_per_subtype: 5
  data.synth.cub_per_shape_type: 5
  data.synth.image_height: 96
  data.synth.image_width: 128
  preprocess.image_size: 64
  train.epochs: 2
  train.max_steps_per_epoch: 1
  train.batch_size: 4
  train.artifacts_every_epochs: 1
  eval.qualitative_count: 2
  perf.latency_repeats: 3
paper:   # the paper's schedule on real data, for a GPU (fill data.real.* first)
  data.source: real
  preprocess.image_size: 256
  train.epochs: 500
  train.max_steps_per_epoch: 0
  train.lr: 1.0e-4
  train.lr_after_subdivision: 1.0e-5
  train.meanshape_lr_scale: 1.0
  train.num_workers: 4
  train.deterministic: true  # on CUDA: seeded, not bit-exact (docs/reproducibility.md)
  train.artifacts_every_epochs: 20
  eval.qualitative_count: 16
  perf.latency_repeats: 100
