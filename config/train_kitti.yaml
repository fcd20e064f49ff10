# Training on KITTI raw converted to bags (`objdepth kitti2mcap`), the paper's settings (Sec. IV-A), for a GPU.
# Every key is defined, with its default and meaning, in objdepth_ros/train/config.py.
#   objdepth train-objects --config config/train_kitti.yaml --data bags/kitti_object_train --out runs/objnet
#   objdepth train --config config/train_kitti.yaml --data bags/kitti_raw/* --out runs/kitti_full \
#       --objects-checkpoint runs/objnet/checkpoints/last.pt
# Multi-GPU: torchrun --nproc_per_node 4 -m objdepth_ros.cli train ... (optim.batch_size is the global batch).

model: model_paper.yaml        # ResNet18 DepthNet/PoseNet at 640x192, DenseNet121 ObjectNet
mode: full                     # baseline | no-scale | no-joint | full (Table II rows)

data:
  frame_step: 1                # windows (t-1, t, t+1) at 10 Hz
  min_translation: 0.05        # m: skip windows where the camera stands still (from /gt/odom)
  min_image_change: 0.01       # the same test from images, for bags without odometry
  max_gap: 1.5                 # never span a stamp gap above 1.5 frame intervals
  cache_dir: cache/kitti_640x192   # decoded frames as memory-mapped .npy (about 0.6 MB per frame)

augment:                       # paper: flip + colour jitter +-0.2 / +-0.2 / +-0.2 / hue +-0.1
  flip_p: 0.5
  color_p: 0.5                 # Monodepth2 applies the jitter to half of the windows
  brightness: 0.2
  contrast: 0.2
  saturation: 0.2
  hue: 0.1

schedule:                      # 20 epochs; lr 1e-4 -> 1e-5 and joint fine-tuning for the last 5
  unit: epoch
  length: 20
  lr_drop: 15
  joint_start: 15

optim:
  lr: 1.0e-4
  lr_factor: 0.1
  batch_size: 6                # the paper's batch (its scale curve's median is over 6 images)
  weight_decay: 0.0
  head_lr_scale: 1.0            # mode full, joint stage: the ObjectNet head learns at lr * this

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
  photometric:
    ssim_weight: 0.85          # alpha
    smoothness_weight: 1.0e-3  # lambda
    automask: true
  static_test:
    ratio: 1.25
    margin: 0.01
    min_pixels: 20
  scale_weight: 0.05           # beta

objects:
  source: objectnet            # detections of the pretrained ObjectNet (gt: ground-truth boxes)
  pretrained: null             # or --objects-checkpoint
  min_mask_fraction: 0.2
  max_objects: 16

pretrain:                      # objdepth train-objects (M3D-RPN: SGD, poly decay, mirror p 0.5)
  steps: 50000
  batch_size: 2
  optimizer: sgd
  lr: 0.004
  momentum: 0.9
  weight_decay: 5.0e-4
  flip_p: 0.5
