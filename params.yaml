# The only source of settings, and what DVC records: every stage runs with the values below.
# Read through pipeline/config.py (typed, unknown keys rejected). `profile:` names the preset
# of profiles.yaml last applied; `python -m pipeline profile tiny|cpu|paper` (or
# `make repro PROFILE=...`) writes that preset's values into the sections below.
profile: cpu

data:
  source: synthetic          # synthetic | real (then fill data.real.* with local paths)
  on_bad_record: error       # error | skip (skips are counted in meta.json)
  synth:
    seed: 0
    image_height: 192
    image_width: 256
    p3d_per_subtype: 24      # instances per Pascal-like CAD sub-type, all splits together
    cub_per_shape_type: 40   # bird instances per has_shape type, all splits together
    val_fraction: 0.1
    test_fraction: 0.2
    coarse_mask_resolution: 28
    coarse_boundary_noise: 1.5
  real:
    cub_images: null         # .../CUB_200_2011
    cub_annotations: null    # .../UCMR_CUB_data/cub
    pascal_root: null        # .../PASCAL3D+_release1.1
    pascal_masks: null       # segmenter outputs: <dir>/<source>/...
    # Pascal3D+ ground-truth masks, per object before the segmenter's (official order
    # VOC > SBD > CMR; the test split takes only these). null = source not used.
    voc_root: null           # .../VOC2012 (SegmentationObject/, SegmentationClass/)
    sbd_root: null           # SBD benchmark_RELEASE/dataset (inst/*.mat) or masks_hariharan
    cmr_masks: null          # CMR masks_cmr: <class>.mat with `segmentations` polygons

preprocess:
  image_size: 64
  pad_factor: 0.05
  jitter_factor: 0.05
  flip_probability: 0.5

model:
  nz_feat: 256
  texture_size: 0            # 0 = image size (paper: 256 at 256 px)
  deform_hidden: 512
  deform_dropout: 0.2
  pose_dropout: 0.5
  imagenet_weights: null     # local torchvision resnet18 state dict; null = train from scratch

loss:
  # Paper, supplementary Table "Loss weights". The official README uses pose_reg 0.1 and
  # style 0.005 for Pascal3D+ (paper: 2.0 and 0.05); CUB agrees with the paper.
  p3d: {mask: 100.0, smooth_shape: 6.0, smooth_deform: 1.8, deform: 0.05, pose: 20.0,
        pose_reg: 2.0, color: 0.03, style: 0.05, percept: 0.8}
  cub: {mask: 20.0, smooth_shape: 1.2, smooth_deform: 0.18, deform: 0.005, pose: 2.0,
        pose_reg: 0.1, color: 0.12, style: 0.02, percept: 3.2}
  vgg_weights: null          # local VGG16 weights for LPIPS; null = perceptual term off
  flip_predictions: true     # official symmetry trick (mirror GT and predicted cameras)

train:
  epochs: 10
  batch_size: 16
  # Paper: 1e-4 then 1e-5 over ~150k steps (the paper profile). Adam moves a meanshape vertex
  # by about lr per step, so the cpu profile's few hundred steps need 10x the rate.
  lr: 0.001
  lr_after_subdivision: 0.0001
  # Adam moves a vertex by about its LR per step, so a meanshape can travel at most
  # lr * scale * steps: 1e-4 x 150k = 15 in the paper, 1e-3 x 180 = 0.18 here (the sphere's
  # radius is 0.25). The cpu profile gives the meanshapes 10x the network's LR; paper: 1.
  meanshape_lr_scale: 10.0
  subdivide_at: 0.7          # paper: epoch 350 of 500
  seed: 1234
  # true: CPU bit-exact (same thread count), CUDA seeded only; "strict": bit-exact on every
  # device or an error naming the op without a deterministic kernel; false: seeded only
  deterministic: true
  num_workers: 0
  # CPU threads of each train, evaluate and perf stage. Bit-exact CPU results hold for
  # one count only, so it is fixed here rather than taken from the machine: run stages
  # side by side for speed (`make repro JOBS=N`). 0 = torch's default (OMP_NUM_THREADS).
  cpu_threads: 1
  log_every_epochs: 1
  artifacts_every_epochs: 2
  amp_bf16: false
  max_steps_per_epoch: 18    # 0 = whole split; caps CPU cost per setting (cpu: 180 steps)
  # Launch keys (left out of the params hash: changing them resumes, never restarts).
  # > 1: `python -m stages.train` relaunches itself under torchrun with this many
  # processes (one per GPU); multi-node rendezvous: env MCMR_TORCHRUN_ARGS (README).
  nproc_per_node: 1
  dist_timeout_s: 1800       # a collective (rank 0 saving while the others wait) may take this long

eval:
  mask_threshold: 0.5        # official code uses > 0 (about 1 px dilation)
  voxel_resolution: 32
  global_alignment: false    # U-CMR mean bbox alignment before 3D IoU
  inception_weights: null    # local torchvision inception_v3 weights; null = no FID
  qualitative_count: 6

perf:    # the perf stage's measurements (latency, memory), apart from the evaluation protocol
  latency_repeats: 20        # timed forward passes after the warm-up

# One entry per training setting of the paper's tables; a setting shared by tables is one entry.
# `dvc repro` runs train@<name> and evaluate@<name> for each. Without ImageNet weights
# (model.imagenet_weights: null) a `pretrained: true` setting trains from scratch, so a
# `*_scratch` setting would repeat it exactly: it names that setting as its `twin` (checked
# at load: equal but for `pretrained` and the description), and its train stage then
# records the alias and trains nothing.
settings:
  aeroplane_n8:  {dataset: p3d, classes: [aeroplane],
                  masks: maskrcnn, meanshapes: 8, subdivision: [3, 4], pretrained: true, twin: null}
  car_n10:       {dataset: p3d, classes: [car],
                  masks: maskrcnn, meanshapes: 10, subdivision: [3, 4], pretrained: true, twin: null}
  aerocar_n2_maskrcnn: {dataset: p3d, classes: [aeroplane, car],
                  masks: maskrcnn, meanshapes: 2, subdivision: [3, 4], pretrained: true, twin: null}
  aerocar_n1: {dataset: p3d, classes: [aeroplane, car],
                  masks: pointrend, meanshapes: 1, subdivision: [3, 4], pretrained: true, twin: null}
  aerocar_n2: {dataset: p3d, classes: [aeroplane, car],
                  masks: pointrend, meanshapes: 2, subdivision: [3, 4], pretrained: true, twin: null}
  aerocar_n2_scratch: {dataset: p3d, classes: [aeroplane, car],
                  masks: pointrend, meanshapes: 2, subdivision: [3, 4], pretrained: false, twin: aerocar_n2}
  auto4_n1: {dataset: p3d, classes: [bicycle, bus, car, motorbike],
                  masks: pointrend, meanshapes: 1, subdivision: [3, 4], pretrained: true, twin: null}
  auto4_n4: {dataset: p3d, classes: [bicycle, bus, car, motorbike],
                  masks: pointrend, meanshapes: 4, subdivision: [3, 4], pretrained: true, twin: null}
  auto4_n4_l3: {dataset: p3d, classes: [bicycle, bus, car, motorbike],
                  masks: pointrend, meanshapes: 4, subdivision: [3, 3], pretrained: true, twin: null}
  auto4_n4_l4: {dataset: p3d, classes: [bicycle, bus, car, motorbike],
                  masks: pointrend, meanshapes: 4, subdivision: [4, 4], pretrained: true, twin: null}
  auto4_n4_maskrcnn: {dataset: p3d, classes: [bicycle, bus, car, motorbike],
                  masks: maskrcnn, meanshapes: 4, subdivision: [3, 4], pretrained: true, twin: null}
  auto4_n4_scratch: {dataset: p3d, classes: [bicycle, bus, car, motorbike],
                  masks: pointrend, meanshapes: 4, subdivision: [3, 4], pretrained: false, twin: auto4_n4}
  all12_n1: {dataset: p3d, classes: [aeroplane, bicycle, boat, bottle, bus, car, chair,
                  diningtable, motorbike, sofa, train, tvmonitor],
                  masks: pointrend, meanshapes: 1, subdivision: [3, 4], pretrained: true, twin: null}
  all12_n12: {dataset: p3d, classes: [aeroplane, bicycle, boat, bottle, bus, car, chair,
                  diningtable, motorbike, sofa, train, tvmonitor],
                  masks: pointrend, meanshapes: 12, subdivision: [3, 4], pretrained: true, twin: null}
  cub_n1:        {dataset: cub, classes: [bird],
                  masks: gt, meanshapes: 1, subdivision: [3, 4], pretrained: true, twin: null}
  cub_n10:       {dataset: cub, classes: [bird],
                  masks: gt, meanshapes: 10, subdivision: [3, 4], pretrained: true, twin: null}
  cub_n14:       {dataset: cub, classes: [bird],
                  masks: gt, meanshapes: 14, subdivision: [3, 4], pretrained: true, twin: null}
  cub_n14_scratch: {dataset: cub, classes: [bird],
                  masks: gt, meanshapes: 14, subdivision: [3, 4], pretrained: false, twin: cub_n14}
  cub_n18:       {dataset: cub, classes: [bird],
                  masks: gt, meanshapes: 18, subdivision: [3, 4], pretrained: true, twin: null}

# Seed replicas: the settings the claims compare (Table 4's 1-vs-N pairs, Table 5's three
# subdivision rows, the 2-class selection) twice more, each trained with train.seed + `seed`.
# Their own pipeline, seeds/dvc.yaml (`make repro-seeds`; a plain `dvc repro` leaves them
# out): outputs under seeds/, and the claims decided over the 3 seeds in seeds/README.md.
# A replica names its setting and seed index; every other field is the setting's, read from
# `settings:` (its train stage depends on settings.<replica_of> and seeds.<name>). `dataset`
# and `masks` are repeated for seeds/dvc.yaml's data paths (checked at load).
seeds:
  aerocar_n1-s1: {replica_of: aerocar_n1, seed: 1, dataset: p3d, masks: pointrend}
  aerocar_n1-s2: {replica_of: aerocar_n1, seed: 2, dataset: p3d, masks: pointrend}
  aerocar_n2-s1: {replica_of: aerocar_n2, seed: 1, dataset: p3d, masks: pointrend}
  aerocar_n2-s2: {replica_of: aerocar_n2, seed: 2, dataset: p3d, masks: pointrend}
  auto4_n1-s1: {replica_of: auto4_n1, seed: 1, dataset: p3d, masks: pointrend}
  auto4_n1-s2: {replica_of: auto4_n1, seed: 2, dataset: p3d, masks: pointrend}
  auto4_n4-s1: {replica_of: auto4_n4, seed: 1, dataset: p3d, masks: pointrend}
  auto4_n4-s2: {replica_of: auto4_n4, seed: 2, dataset: p3d, masks: pointrend}
  auto4_n4_l3-s1: {replica_of: auto4_n4_l3, seed: 1, dataset: p3d, masks: pointrend}
  auto4_n4_l3-s2: {replica_of: auto4_n4_l3, seed: 2, dataset: p3d, masks: pointrend}
  auto4_n4_l4-s1: {replica_of: auto4_n4_l4, seed: 1, dataset: p3d, masks: pointrend}
  auto4_n4_l4-s2: {replica_of: auto4_n4_l4, seed: 2, dataset: p3d, masks: pointrend}
  all12_n1-s1: {replica_of: all12_n1, seed: 1, dataset: p3d, masks: pointrend}
  all12_n1-s2: {replica_of: all12_n1, seed: 2, dataset: p3d, masks: pointrend}
  all12_n12-s1: {replica_of: all12_n12, seed: 1, dataset: p3d, masks: pointrend}
  all12_n12-s2: {replica_of: all12_n12, seed: 2, dataset: p3d, masks: pointrend}

# What each setting and seed replica is, for people: the report page shows it and the
# MLflow experiments quote it. Its own section, so that editing a description reruns no
# stage that computes (only the report, which prints it).
descriptions:
  aeroplane_n8: "Table 2 indep., aeroplane, N = 8 CAD sub-types"
  car_n10: "Table 2 indep., car, N = 10 CAD sub-types"
  aerocar_n2_maskrcnn: "Table 2 joint; supp. masks table (Mask R-CNN)"
  aerocar_n1: "Table 4, 2 classes, 1 meanshape"
  aerocar_n2: "Table 4, 2 classes, 2 meanshapes; supp. masks (PointRend); supp. pretrain"
  aerocar_n2_scratch: "supp. pretrain table, no ImageNet pre-training"
  auto4_n1: "Table 4, 4 automotive classes, 1 meanshape"
  auto4_n4: "Table 4 and Table 5 (3->4); supp. masks (PointRend); supp. pretrain"
  auto4_n4_l3: "Table 5, fixed level 3"
  auto4_n4_l4: "Table 5, fixed level 4"
  auto4_n4_maskrcnn: "supp. masks table (Mask R-CNN)"
  auto4_n4_scratch: "supp. pretrain table, no ImageNet pre-training"
  all12_n1: "Table 4, 12 classes, 1 meanshape"
  all12_n12: "Table 4, 12 classes, 12 meanshapes"
  cub_n1: "Table 3 (1 meanshape); supp. CUB meanshape counts"
  cub_n10: "supp. CUB meanshape counts"
  cub_n14: "Table 3 (14 meanshapes); supp. CUB counts; supp. CUB pretrain"
  cub_n14_scratch: "supp. CUB pretrain table, no ImageNet pre-training"
  cub_n18: "supp. CUB meanshape counts"
  aerocar_n1-s1: "aerocar_n1, seed 1"
  aerocar_n1-s2: "aerocar_n1, seed 2"
  aerocar_n2-s1: "aerocar_n2, seed 1"
  aerocar_n2-s2: "aerocar_n2, seed 2"
  auto4_n1-s1: "auto4_n1, seed 1"
  auto4_n1-s2: "auto4_n1, seed 2"
  auto4_n4-s1: "auto4_n4, seed 1"
  auto4_n4-s2: "auto4_n4, seed 2"
  auto4_n4_l3-s1: "auto4_n4_l3, seed 1"
  auto4_n4_l3-s2: "auto4_n4_l3, seed 2"
  auto4_n4_l4-s1: "auto4_n4_l4, seed 1"
  auto4_n4_l4-s2: "auto4_n4_l4, seed 2"
  all12_n1-s1: "all12_n1, seed 1"
  all12_n1-s2: "all12_n1, seed 2"
  all12_n12-s1: "all12_n12, seed 1"
  all12_n12-s2: "all12_n12, seed 2"
