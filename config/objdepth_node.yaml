# Parameters of the objdepth node (objdepth_node / ros2 run objdepth_ros objdepth_node / launch/objdepth.launch.py).
# Load with: objdepth_node --ros-args --params-file config/objdepth_node.yaml -p checkpoint:=model.pt \
#                -r image:=/camera/image_raw -r camera_info:=/camera/camera_info
# Every parameter, its default and its meaning is defined in objdepth_ros/ros/params.py; this file lists
# them all with their defaults (a test keeps the two equal). The node name is objdepth, so ~/depth/image is
# /objdepth/depth/image; rename it with --ros-args -r __node:=NAME (then use NAME: below or /**:).
# Live parameters (ros2 param set /objdepth NAME VALUE): perception.score_threshold, perception.nms_iou,
# perception.scale_correction, publish.*, points.stride, log_throttle_s; every other one is read-only once the node runs.
objdepth:
  ros__parameters:
    checkpoint: ""                          # model checkpoint file (objdepth train output); required
    device: "cpu"                           # cpu | cuda | auto (cuda when available)
    precision: "auto"                       # auto | fp32 | bf16 | fp16 (GPU) (auto: bf16 only where native and faster); empty = the checkpoint's
    backend: "torch"                        # torch | onnxruntime | openvino | auto (times the installed ones at start-up;
                                            # torch while online_finetune.enabled: docs/node.md)
    onnx_dir: ""                            # objdepth export output for the ONNX backends; empty = export into ~/.cache/objdepth_ros
    int8: false                             # ONNX backends: int8 DepthNet/PoseNet of objdepth export --int8
    parallel_networks: "auto"               # auto | on | off: networks side by side on shares of the threads (auto: off in the node: side by side stalled live frames)
    memory_format: ""                       # nchw | channels_last; empty = the checkpoint's setting
    threads: 0                              # intra-op threads for inference, all networks together; 0 = torch's default
    warmup: true                            # run the networks once at startup so the first frames do not pay the kernel set-up
    image_transport: "raw"                  # raw: input 'image' (Image rgb8/bgr8/mono8) | compressed: '<image>/compressed'
    image_topic: ""                         # DEPRECATED: remap instead (-r image:=/camera/image_raw)
    jpeg_reduced_decode: true               # compressed: decode a JPEG at 1/2, 1/4 or 1/8 size (libjpeg DCT scaling, K scaled) when that still covers the networks' largest input
    compressed: false                       # DEPRECATED: image_transport: compressed
    camera_info_topic: ""                   # DEPRECATED: remap instead (-r camera_info:=/camera/camera_info)
    queue_size: 2                           # frames waiting for inference; when full the oldest is dropped (and counted)
    input_reliability: "best_effort"        # best_effort (sensor data) | reliable (lossless bag replay)
    odom_frame: "odom"                      # fixed frame of ~/odom and /tf (REP 105): base_frame at the first frame
    base_frame: "base_link"                 # robot body frame (x forward, y left, z up); ~/odom is its pose; "" = the camera's
    camera_frame: ""                        # camera (optical) frame of the mount; empty = the image header's frame_id
    output_reliability: "reliable"          # QoS of the outputs: reliable | best_effort
    output_depth: 5                         # QoS history depth of the outputs
    log_throttle_s: 5.0                     # each kind of repeated warning is logged at most this often (s) (live)
    status_period_s: 5.0                    # period of the counters on ~/status (JSON) and in the log (s); 0 = off
    sync:
      slop_ms: 5.0                          # pair an image with the nearest CameraInfo at most this far in stamp (ms)
      max_waiting: 10                       # images kept while waiting for their CameraInfo (oldest dropped)
    camera_mount:                           # base_frame -> camera frame
      source: "parameters"                  # parameters | tf (looked up on /tf, /tf_static; needs tf2_msgs)
      xyz: [1.08, -0.26, 1.65]              # camera position in base_frame (m); default: KITTI's camera on its car
      rpy: [-1.5707963267948966, 0.0, -1.5707963267948966]  # roll pitch yaw (rad): optical frame looking along x
      publish: true                         # publish the parameter mount on /tf_static (where tf2_msgs imports)
    publish:                                # all live
      colormap: true                        # publish ~/depth_colormap (rgb8, near = warm)
      markers: true                         # publish ~/objects/markers (MarkerArray cuboids and labels)
      objects: true                         # publish ~/objects (Detection3DArray, where vision_msgs imports)
      odom: true                            # publish ~/odom (nav_msgs/Odometry of base_frame in odom, scale-corrected)
      tf: true                              # publish odom -> base_frame on /tf (where tf2_msgs imports)
      points: false                         # publish ~/points (PointCloud2 xyz + rgb from the depth)
    points:
      stride: 4                             # use every n-th depth pixel in each direction for ~/points
    record:
      path: ""                              # record the outputs (+ /tf, /tf_static, Detection3DArray) to this MCAP bag; empty = off
    perception:
      objects: true                         # run ObjectNet (false: depth and ego-motion only)
      score_threshold: -1.0                 # ObjectNet score threshold in [0, 1]; -1 = the checkpoint's (live)
      nms_iou: -1.0                         # ObjectNet's 2D NMS IoU in (0, 1]; -1 = the checkpoint's (live)
      input_size: [0, 0]                    # DepthNet/PoseNet input (w, h), multiples of 32; [0, 0] = checkpoint's
      window: 3                             # frames in the sliding window
      max_gap_s: 1.0                        # a longer gap between frames resets the window and tracks (s)
      min_association_score: 1.75           # association score (paper, max 3.5) below which an object starts a new track
      static_speed: 1.5                     # objects slower than this w.r.t. the ground are static (m/s)
      scale_correction: true                # rescale depth and PoseNet translation by scale_source's factor (live)
      scale_source: ground                  # scale from: ground (the road ahead at camera_height) | depth (the boxes' depth on their pixels) | motion (static objects' pose changes)
      camera_height: 1.65                   # scale_source ground: the camera's height above the road (m; the camera mount's z)
      min_object_pixels: 20                 # scale_source depth: depth pixels a box must cover to count
      scale_objects: static                 # scale_source depth: boxes of static (tracked slower than static_speed; every box while none is) | all
      scale_in_view: false                  # scale_source depth: only boxes the image border does not cut give the scale (ObjectNet puts cut ones far)
      scale_filter: 0.3                     # weight of one frame's scale estimate in the filter (0..1]
      max_scale_step: 2.0                   # a frame's scale estimate must be within this factor
      min_translation: 0.05                 # camera translation below which scale is not updated (m)
      consistent_translation: true          # fit PoseNet's translation to DepthNet's depth (photometric 1-D search) before the one scale applies
      fit_pixels: 32768             # that search runs on at most this many pixels (k x k block means); 0 = full resolution
      speed_filter: 0.5                     # weight of one frame's speed in a track's smoothed speed
    online_finetune:
      enabled: false                        # self-supervised fine-tuning on the live stream, beside inference
      lr: 1.0e-5                            # learning rate of the fine-tuning steps (Adam)
      min_interval_s: 0.0                   # at least this long between two steps (s)
      threads: 1                            # intra-op threads of the fine-tuning thread; 0 = torch's count (two teams on two cores stalled frames)
      nice: 0                               # niceness of the fine-tuning thread, 0-19 (Linux, per thread): higher yields the CPU to inference
      swap_every: 1                         # steps between two weight swaps into the inference model
      checkpoint_path: ""                   # where fine-tuned checkpoints go (atomic writes); empty = <checkpoint>.finetuned.pt
      checkpoint_every_s: 60.0              # write a checkpoint this often (s)
      divergence_ratio: 3.0                 # roll back when a loss exceeds this multiple of the running mean (or is NaN)
      warmup_steps: 3                       # steps before the divergence test applies
      holdout_every: 0                      # every n-th window is held back to validate the new weights on (0: no validation)
      holdout_windows: 8                    # held-back windows kept (the newest)
      validate_every: 20                    # verified steps between two validations
      holdout_tolerance: 0.0                # new weights may be worse on the held-back windows by this fraction; worse rolls back
      min_spread_ratio: 0.0                 # roll back when the held-back depth spread falls below this fraction of the start's (collapse guard)
      min_image_change: 0.0                 # skip windows whose frames differ less (mean |difference|, 0..1): a standing camera
