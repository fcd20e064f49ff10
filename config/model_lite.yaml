# Model configuration: the CPU "lite" networks (training on synthetic drives on a few cores, tests).
# Same architecture families as config/model_paper.yaml, with fewer channels and a lower input size;
# keys not given take the defaults of config/model_paper.yaml. See docs/models.md for measured cost.
# ImageNet weights do not fit these widths: lite models train from scratch.

input_size: [320, 96]       # (width, height) of DepthNet/PoseNet input; multiples of 32
precision: fp32             # fp32 | bf16
channels_last: false

depth:
  encoder: resnet18
  width: 0.5                # 32-32-64-128-256 encoder channels
  decoder_channels: [8, 16, 32, 64, 128]

pose:
  encoder: resnet18
  width: 0.5
  decoder_channels: 128
  forward_init: 0.05        # start moving forward (Monodepth2: 0); without it PoseNet locks onto a lateral shift

objects:
  input_size: null          # = input_size (320x96): feature map 20x6
  growth_rate: 16           # a small DenseNet: 3-6-8-4 layers, growth 16 -> 162 output channels
  block_config: [3, 6, 8, 4]
  num_init_features: 32
  bn_size: 4
  head_channels: 128
  bins: 32                  # capped at the feature height (6)
  classes: [Car]            # the synthetic world has cars only
