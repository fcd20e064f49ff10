# Model configuration: the paper's DepthNet and PoseNet (ResNet18 at 640x192, as config/model_paper.yaml) with
# the small ObjectNet of config/model_lite.yaml, also at 640x192. Deviation from the paper, for rate: the
# paper's DenseNet121 ObjectNet (25 GFLOP at 640x192) is two thirds of a frame on a 2-core CPU and keeps the
# full pipeline near 3 Hz; this one (a DenseNet of 3-6-8-4 layers, growth 16, 128-channel head) lets it reach
# 6.5-7.0 Hz with OpenVINO int8 depth + pose (3.1 Hz with the paper's ObjectNet, measured the same way). Its
# speed and its AP against the paper's ObjectNet at the same training steps: docs/node.md "A lighter
# ObjectNet". Keys not given take config/model_paper.yaml's defaults.

input_size: [640, 192]      # DepthNet and PoseNet input (the paper's)

objects:
  input_size: null          # = input_size: 640x192 (the paper's resolution; feature map 40x12)
  growth_rate: 16           # model_lite.yaml's DenseNet: 3-6-8-4 layers, growth 16 -> 162 output channels
  block_config: [3, 6, 8, 4]
  num_init_features: 32
  bn_size: 4
  head_channels: 128
