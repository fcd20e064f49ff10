# The paper's method (Sec. III-IV) on KITTI raw converted to bags (`objdepth kitti2mcap`), for a GPU. Every
# training key is written out here (nothing inherited from the defaults in objdepth_ros/train/config.py, where
# each key is defined); the model is config/model_paper.yaml. test/test_train_paper_config.py checks this file
# against a table written from the paper. A value that is not the paper's says so ("deviation:"), with its
# reason and the paper's value, which the same key accepts.
#   objdepth train-objects --config config/train_kitti.yaml --data bags/kitti_object_train --out runs/objnet \
#       --imagenet-weights densenet121-a639ec97.pth
#   objdepth train --config config/train_kitti.yaml --data bags/kitti_raw/* --out runs/kitti_full \
#       --objects-checkpoint runs/objnet/checkpoints/last.pt --imagenet-weights resnet18-f37072fd.pth
#   objdepth train --config config/train_kitti.yaml --print-config     # the resolved configuration
# Multi-GPU: torchrun --nproc_per_node 4 -m objdepth_ros.cli train ... (optim.batch_size is the global batch).

model: model_paper.yaml        # ResNet18 DepthNet/PoseNet at 640x192, DenseNet121 ObjectNet (Sec. IV-A)
model_overrides:
  require_imagenet: true       # the encoders start from ImageNet (Sec. IV-A; Monodepth2): training refuses to
                               # start without the torchvision files; --from-scratch is the explicit escape
  imagenet_weights: []         # or --imagenet-weights resnet18.pth (train) / densenet121.pth (train-objects)
  # depth range: model_paper.yaml's min_depth 0.1, max_depth 100 (a deviation, with its reason there; the paper's
  # [0.1, 80] is `max_depth: 80.0` in the model config: baseline mode refuses depth-range overrides here)
  pose:
    forward_init: 0.05         # deviation: PoseNet's first pose moves 1/20 of the initial depth forward, where
                               # Monodepth2 starts at ~0; from scratch that start locked onto a sideways motion
                               # (median-scaled abs rel 0.65 vs 0.29, docs/training.md "Why self-supervised
                               # depth got worse"); the paper's value: 0.0
mode: full                     # baseline | no-scale | no-joint | full (Table II rows); full is the method

data:
  frame_step: 1                # windows (t-1, t, t+1) at 10 Hz (Sec. III-A: s in {-1, 1})
  min_translation: 0.05        # m: static frames removed (Sec. IV-B, after Zhou et al.), from /gt/odom
  min_image_change: 0.01       # the same test from images, for bags without odometry
  max_gap: 1.5                 # never span a stamp gap above 1.5 frame intervals
  cache_dir: cache/kitti_640x192   # decoded frames as memory-mapped .npy (about 0.6 MB per frame)
  max_memory_mb: 4096          # without cache_dir: decoded frames kept in memory up to this

augment:                       # Sec. IV-A: random horizontal flips and colour jitter for DepthNet and PoseNet;
  enabled: true                # ObjectNet sees unflipped frames and its poses are flipped to match
  flip_p: 0.5                  # Monodepth2's flip probability (the paper: "random horizontal flips")
  color_p: 0.5                 # Monodepth2 applies the jitter to half of the windows
  brightness: 0.2              # +-0.2
  contrast: 0.2                # +-0.2
  saturation: 0.2              # +-0.2
  hue: 0.1                     # +-0.1 (Monodepth2's)
  gamma: 0.0                   # the camera-appearance keys beyond the paper (sim-to-real) are off:
  white_balance: 0.0           # real KITTI frames need no randomised camera
  vignetting: 0.0
  blur_sigma: 0.0
  noise_std: 0.0

schedule:                      # Sec. IV-A: 20 epochs; lr 1e-4 -> 1e-5 and joint fine-tuning for the last 5
  unit: epoch
  length: 20
  lr_drop: 15
  joint_start: 15

optim:
  lr: 1.0e-4                   # Adam (Monodepth2)
  lr_factor: 0.1               # 1e-5 for the last 5 epochs
  batch_size: 6                # Sec. IV-C: "the entire batch of inputs with batch size as 6"
  weight_decay: 0.0
  head_lr_scale: 1.0           # the ObjectNet head learns at the same lr in the joint stage

run:
  precision: fp32
  num_workers: 12              # Monodepth2: 12 loader processes
  seed: 0
  threads: 0
  log_every: 50
  image_every: 2000
  checkpoint_every: 2000
  val_every: 2000
  val_batches: 50

loss:
  photometric:                 # Sec. III-B, Eq. 9-11 (Monodepth2's form)
    ssim_weight: 0.85          # alpha
    smoothness_weight: 1.0e-3  # lambda (Monodepth2's; the paper does not state it)
    automask: true             # Monodepth2's identity automasking, which the paper follows
    identity_noise: 1.0e-5     # Monodepth2's tie-break noise on the identity errors
    use_objects: true          # the object-aware composite view (Eq. 8)
    camera_candidates: false   # the paper: only the composite view competes in the per-pixel minimum
    mask_out_of_view: true     # deviation: a reprojection outside the source image (border-padded: it samples
                               # the edge colour) never wins the per-pixel minimum; Monodepth2 lets it compete.
                               # Kept because forward motion sends the image borders out of view every frame
                               # (not measured on KITTI); the paper's value: false
    padding_mode: border       # Monodepth2's grid_sample padding
  static_test:                 # Sec. III-D: static if the errors with T and with L_s L_t^-1 are "close enough"
    ratio: 1.25                # e_cam <= ratio * e_obj + margin (the paper gives no numbers)
    margin: 0.01
    two_sided: false           # deviation: one-sided (e_cam need not also be >= e_obj / ratio): with detected
                               # poses a parked car's own warp is the worse one (e_obj median 0.16 vs e_cam
                               # 0.03), and the two-sided test passed 14 of 93 detections, 11 of them movers
                               # (docs/training.md "The static test and the scale target"); the paper: true
    max_object_error: null     # no cap on e_obj (the paper has none)
    max_background_ratio: 3.0  # deviation: also e_cam <= 3 x the background's camera-warp error, which keeps
                               # every parked car and rejects half of the movers the one-sided test passes
                               # (76 passed, 17 moving, against 87 and 28); the paper's test: null
    min_pixels: 20             # objects with fewer valid pixels stay undecided
    ssim_weight: null          # the errors use loss.photometric.ssim_weight
  scale_weight: 0.05           # beta (Sec. III-D), in the paper's units (objects scaled by 0.02)
  scale_target: pose           # Eq. 12: tran(L_s^i (L_t^i)^-1) of each static object
  scale_reduce: mean           # Eq. 12: (1/N) sum over the static objects (median: the robust variant)
  scale_pooling: pair          # one target per (sample, source) pair, as Eq. 12
  scale_detach_objects: false  # L_final = L_photo + beta L_scale as written: in the joint stage the scale loss
                               # reaches the ObjectNet head too (true: the target is a constant)
  scale_push: depth            # scale_target depth only (unused here)
  scale_objects: all           # scale_target depth only (unused here: pose uses the static objects, Eq. 12)
  object_warp: all             # Eq. 7 "applied to all the associated objects": parked cars too, which is how
                               # the joint stage's photometric loss reaches the head through every object
  object_depth_weight: 0.0     # the paper has no box-depth term on the warped objects' pixels
  object_depth_from_scratch: false  # (unused at weight 0) the term also in runs that start from scratch
  init_anchor_weight: 0.0      # the paper has no hold on the depth of the run a fine-tuning starts from
  init_anchor_margin: 0.25     # (unused at weight 0) the free band of that hinge, in log depth
  box_depth_in_view: false     # the paper takes every box's depth (unused here: scale_target pose, no box-depth term)

objects:
  source: objectnet            # detections of the pretrained ObjectNet (Sec. IV-A; gt: ground-truth boxes)
  pretrained: null             # or --objects-checkpoint
  min_mask_fraction: 0.2       # a detection owns the panoptic instance covering >= 20 % of its 2D box
  max_objects: 16
  scale: 0.02                  # Sec. IV-C: objects scaled by 0.02, "the right scale to be 50"
  association: one_to_one      # deviation: greedy one-to-one by descending score (the paper: each target takes
                               # its best-scoring source object, `best`), so two detections of one car cannot
                               # both take it
  association_min_score: 1.75  # deviation: pairs below this stay unassociated (the paper: every target has a
                               # partner, 0): the shape term alone gives 1.5 to any two similar cars, so a car
                               # that just entered the view would take a neighbour's pose change

pretrain:                      # objdepth train-objects (M3D-RPN: SGD, poly decay, mirror p 0.5)
  steps: 50000
  batch_size: 2
  optimizer: sgd
  lr: 0.004
  momentum: 0.9
  weight_decay: 5.0e-4
  flip_p: 0.5
  ignore: hard
  appearance: false            # beyond M3D-RPN (sim-to-real): no colour jitter on the pretraining images
  crop_width: 0                # M3D-RPN: whole frames (random horizontal crops are an option, docs/demo.md)

init: null                     # the paper trains DepthNet and PoseNet from ImageNet, not from another run
