# Training on synthetic drives (`objdepth synth`) on a small CPU: the lite networks, DepthNet and PoseNet at
# 192x64 (a step costs 1/2.5 of one at 320x96, so 2000 steps fit the budget), ObjectNet at 640x192 (it places
# cars in 3D from their size and position in the image: resolution is what it needs most; docs/models.md).
# Every key is defined, with its default and meaning, in objdepth_ros/train/config.py.
#   objdepth train-objects --config config/train_synth_cpu.yaml --data bags/synth_a bags/synth_b --out runs/objnet
#   objdepth train --config config/train_synth_cpu.yaml --data bags/synth_a bags/synth_b --out runs/full \
#       --objects-checkpoint runs/objnet/checkpoints/last.pt
# docs/training.md gives the measured speed and the Table II results of this config.

model: model_lite.yaml         # the CPU networks
model_overrides:
  input_size: [192, 64]        # DepthNet and PoseNet input
  objects:
    input_size: [640, 192]     # ObjectNet's own input (frames are decoded at this size for it)
    nms_iou: 0.25              # not M3D-RPN's 0.4: on the synthetic rows of parked cars 0.4 left a second box
                               # across two neighbours (22 % of the published cuboids); validation drives s23-30,
                               # the demo's ObjectNet: cuboids right 42.1 -> 50.6 %, cars found 50.2 -> 48.8 %
                               # (docs/demo.md "Second boxes across neighbouring cars")
mode: full

data:
  frame_step: 1
  min_translation: 0.05
  min_image_change: 0.01
  max_gap: 1.5
  cache_dir: null              # small drives: decoded frames stay in memory (about 0.2 MB per frame)

augment:
  flip_p: 0.5
  color_p: 0.5
  brightness: 0.2
  contrast: 0.2
  saturation: 0.2
  hue: 0.1

schedule:                      # steps instead of epochs; the same 3:1 split as the paper's 15 + 5 epochs
  unit: step
  length: 2000
  lr_drop: 1500
  joint_start: 1500

optim:
  lr: 5.0e-4                   # the paper's 1e-4 is for 20 KITTI epochs; 2000 steps need more (docs/training.md:
                               # val abs rel 0.246 vs 0.310 at step 500, full mode, ground-truth boxes)
  lr_factor: 0.1
  batch_size: 4
  weight_decay: 0.0
  head_lr_scale: 1.0           # mode full, joint stage: the ObjectNet head learns at lr * this (docs/training.md)

run:
  precision: auto              # bf16 only where the CPU computes it natively and faster (docs/training.md)
  num_workers: 0               # 2 cores: loading in the main process
  seed: 0
  threads: 2
  log_every: 10
  image_every: 250
  checkpoint_every: 250
  val_every: 250
  val_batches: 8

loss:                          # the CPU recipe's measured choices; config/train_kitti.yaml holds the paper's
  photometric:
    ssim_weight: 0.85
    smoothness_weight: 1.0e-3
    automask: true
    identity_noise: 1.0e-5
    use_objects: true
    camera_candidates: false   # true: camera-only reprojections also compete in the per-pixel minimum: with
                               # detections 0.177 vs 0.195 abs rel after 1000 fine-tuning steps, no gain in the
                               # demo's 300 and 1.5x its step time (docs/training.md)
    mask_out_of_view: true     # reprojections outside the source image never win the minimum (Monodepth2: false)
    padding_mode: border
  static_test:
    ratio: 1.25
    margin: 0.01
    two_sided: false           # one-sided: the two-sided test passed 14 of 93 detections, 11 of them movers
    max_object_error: null
    max_background_ratio: 3.0  # keeps every parked car, rejects half of the passing movers (docs/training.md
                               # "The static test and the scale target on ObjectNet's detections")
    min_pixels: 20
    ssim_weight: null          # follows loss.photometric.ssim_weight
  scale_weight: 2.5            # beta in the paper's units: 50x its 0.05 (= 0.05 per metre), so that the metric
                               # scale converges within 2000 steps (val scale 1.06 vs 1.23 at step 500)
  scale_target: depth          # the scale from the detected boxes' depth against the predicted depth on their
                               # pixels, not from their frame-to-frame motion, which ObjectNet compresses to
                               # 0.46x (docs/training.md: abs rel 0.254 vs 0.353 with detections)
  scale_push: depth            # the depth scale loss moves the depth (both: the translation too)
  scale_objects: all           # k from every box (a box's depth needs no static world); static: those the static
                               # test passes, worse in one fine-tuning (docs/training.md "The scale from the static boxes")
  scale_reduce: median         # scale_target centre | pose only (unused with depth)
  scale_pooling: pair          # scale_target centre | pose only (depth pools one factor per batch)
  scale_detach_objects: true   # scale_target centre | pose only (depth always uses the boxes as constants)
  object_warp: moving          # only the objects the static test finds moving take their own warp: warping every
                               # detection (all, the paper's) gave median-scaled 0.338 vs 0.288 (full) and, with
                               # camera candidates, 0.195 vs 0.177 abs rel (docs/training.md "Detections: what
                               # hurt the depth" and "Camera candidates")
  object_depth_weight: 0.05    # not the paper's: the warped objects' pixels pulled toward their boxes' depth. On 8
                               # validation drives (seeds 23-30) movers 0.202 against the baseline's 0.315 (-36 %),
                               # without it 0.327 (+4 %); 0.2 broke the static depth (docs/training.md)
  object_depth_from_scratch: false  # the term only after --init (the demo): from scratch on detections it made
                               # the depth run away on 4 of 4 runs, from step 0 and from the joint stage (docs/training.md)
  init_anchor_weight: 0.1      # not the paper's: after --init, every pixel without a box target is held within
                               # init_anchor_margin (log) of the starting run's depth. Without it the box-depth term
                               # drove the sky and facades to max_depth with one of three ObjectNets (validation
                               # median-scaled 0.320) and partly with another (0.161); with it 0.133-0.140 for all
                               # three (docs/training.md "The box-depth run-away and the anchor to the starting run")
  init_anchor_margin: 0.25     # the free band: a pixel may move within 28 % of the starting depth at no cost
  box_depth_in_view: false     # true: boxes the image border cuts give no depth target. ObjectNet puts them far,
                               # DepthNet farther: validation 0.162 against 0.138 median-scaled (docs/training.md)

objects:
  source: objectnet
  pretrained: null
  min_mask_fraction: 0.2
  max_objects: 16
  scale: 0.02                  # the paper's object scaling (Sec. IV-C), in the object modes only
  association: one_to_one      # greedy one-to-one (the paper: best, each target its best-scoring source)
  association_min_score: 1.75  # pairs below stay unassociated (the paper: 0)

pretrain:                      # from scratch on a CPU: AdamW converges in far fewer steps than SGD
  steps: 5000                  # Car BEV / 3D AP|R40 moderate at IoU 0.7 on held-out drives: 50.9 / 46.6 on 20
                               # drives of 200 frames, 27.5 / 21.3 on 5 (it over-fits them; docs/models.md);
                               # about 45 min on 2 idle AVX2 cores (0.52 s a step)
  batch_size: 4
  optimizer: adamw
  lr: 0.003
  momentum: 0.9
  weight_decay: 1.0e-4
  flip_p: 0.5
