# Model configuration: the paper's architectures (objdepth_ros.model.config.ModelConfig defaults).
# Every key is optional; a missing key takes the default shown here. See docs/models.md.

input_size: [640, 192]      # (width, height) of DepthNet/PoseNet input; multiples of 32
min_depth: 0.1              # metres: depth at disparity 1 (depth = 1 / (a * disp + b))
max_depth: 100.0            # metres: depth at disparity 0. Deviation from the paper's [0.1, 80] (Sec. IV-A):
                            # Monodepth2's code, on which it builds, uses 100, and evaluation caps predictions
                            # at 80 either way; 80.0 is the paper's value
precision: fp32             # inference arithmetic: fp32 | bf16 (autocast)
channels_last: false        # channels-last (NHWC) memory format for the convolutions
imagenet_weights: []        # torchvision ImageNet files for the encoders (training: --imagenet-weights)
require_imagenet: false     # training refuses to start the encoders from scratch (config/train_kitti.yaml: true)

depth:                      # DepthNet (Monodepth2)
  encoder: resnet18         # resnet18 | resnet34; loads torchvision ImageNet weights at width 1.0
  width: 1.0                # encoder channel multiplier (1.0: 64-64-128-256-512)
  decoder_channels: [16, 32, 64, 128, 256]   # decoder stages, full resolution first

pose:                       # PoseNet (Monodepth2 separate ResNet on 2 stacked frames)
  encoder: resnet18         # resnet18 | resnet34
  width: 1.0                # encoder channel multiplier
  decoder_channels: 256     # squeeze and 3x3 convolution channels
  rotation_scale: 0.01      # the axis-angle output is multiplied by this (Monodepth2)
  translation_scale: 0.01   # the translation output is multiplied by this (Monodepth2)
  forward_init: 0.05        # deviation: start moving forward, 1/20 of the initial depth per frame (Monodepth2 and
                            # the paper: 0, which from scratch locked onto a sideways motion; docs/training.md)

objects:                    # ObjectNet (M3D-RPN)
  input_size: null          # (width, height) of its input, multiples of 32; null = input_size
  growth_rate: 32           # DenseNet121
  block_config: [6, 12, 24, 16]
  num_init_features: 64
  bn_size: 4
  head_channels: 512        # RPN head 3x3 convolution channels (global and depth-aware branch)
  bins: 32                  # row bands of the depth-aware branch, at most H / 16
  classes: [Car, Pedestrian, Cyclist]   # foreground classes; labels of other classes are ignore regions
  anchor_min_height: 0.0625 # smallest anchor height / input height (M3D-RPN: 32 px of 512)
  anchor_max_height: 0.75   # largest anchor height / input height (384 px of 512)
  anchor_count: 12          # anchor heights, geometric between min and max
  anchor_ratios: [0.5, 1.0, 1.5]   # anchor width / height -> 36 anchors
  anchor_subgrid: 1         # M3D-RPN: one place per stride-16 cell (2: the small shapes at 2 x 2 places)
  anchor_subgrid_below: 0.125   # shapes shorter than this x the input height go on that sub-grid
  prior_iou: 0.2            # a label joins its best anchor's 3D prior above this centred IoU
  fg_iou: 0.5               # foreground at IoU >= fg_iou with a label, background below
  best_iou: 0.35            # each label's best anchor is also foreground at IoU >= best_iou
  bg_iou: null              # M3D-RPN: every other anchor is background (no ignore band below fg_iou)
  box_samples: 0.2          # share of each image's anchors sampled for classification
  fg_fraction: 0.2          # share of the samples (and loss weight) for foreground
  weight_2d: 1.0            # weight of -log(IoU) on decoded 2D boxes
  weight_3d: 1.0            # weight of smooth L1 on the standardised 3D targets
  box_loss_mean: anchor     # M3D-RPN: the box losses averaged over foreground anchors ("object": over objects)
  depth_encoding: linear  # M3D-RPN: dz = z - z_a in metres (log: log(z / z_a); docs/models.md)
  depth_uncertainty: false  # M3D-RPN has none (true: a Laplace depth scale per anchor, score x exp(-b); docs/models.md)
  score_thresh: 0.75        # decoding: minimum score
  nms_iou: 0.4              # decoding: 2D NMS IoU
  max_dets: 40              # decoding: detections per image
  pre_nms: 3000             # decoding: best anchors entering NMS
  rotation_refine: true     # decoding: hill-climb rotation_y to fit the 2D box (M3D-RPN's post-optimisation)
