# Synthetic driving world: scene parameters of `objdepth synth` (objdepth_ros.synth).
# These are the defaults (objdepth_ros/synth/config.py defines them; a test keeps this file equal).
# A config passed with --config may hold any subset of these keys; missing keys keep their defaults.
# Units: metres, metres per second, seconds; angles in degrees where the key ends in _deg.
# Ranges are [low, high] and sampled uniformly per drive, lane, building or car from the drive seed.

frames: 200                            # frames in the drive (--frames overrides)
rate_hz: 10.0                          # camera rate; frame k is stamped start_stamp_ns + k / rate_hz
start_stamp_ns: 1600000000000000000    # fixed epoch of frame 0 (integer nanoseconds)
frame_id: camera                       # header.frame_id of every message of the drive

camera:
  width: 640                           # image width (--size WxH overrides); K = KITTI P_rect_02 scaled
  height: 192                          # from 1242 x 375: fx, cx by width/1242, fy, cy by height/375
  height_m: 1.65                       # camera height above the road (KITTI's 1.65 m)
  near_m: 0.05                         # surfaces closer than this camera z are not rendered
  far_m: 400.0                         # the world ends here: nothing farther is rendered (NaN depth, sky)

ego:
  speed_mps: 10.0                      # mean forward speed: about 1 m per frame at 10 Hz
  speed_variation: 0.1                 # relative amplitude of a slow speed oscillation
  speed_period_s: 20.0                 # its period
  lane_wander_m: 0.3                   # lateral wander inside the ego lane (gives gentle yaw changes)
  lane_wander_period_m: 90.0           # along-road period of the wander
  jitter:                              # smooth suspension motion, two sinusoids per channel
    pitch_deg: 0.3
    roll_deg: 0.2
    yaw_deg: 0.2                       # on top of the road's heading
    height_m: 0.015
    period_s: [0.8, 2.5]               # range of the sinusoids' periods

road:
  lanes_per_direction: 2               # the ego drives in the rightmost lane, oncoming traffic on the left
  lane_width_m: 3.5
  parking_width_m: 2.2                 # parking strip between the outer lane and the kerb, both sides
  sidewalk_width_m: 3.0
  kerb_height_m: 0.15                  # sidewalks are slabs this high above the road (kerb step)
  sidewalk_slab_m: 12.0                # along-road length of one sidewalk slab (slabs follow the bends)
  turn_amplitude_m: 6.0                # lateral amplitude of each of the centreline's two sinusoids
  turn_wavelength_m: [300.0, 700.0]    # range of their wavelengths (gentle bends)
  marking_width_m: 0.15                # lane-marking stripe width
  dash_length_m: 3.0                   # dashed lane dividers: paint length
  dash_gap_m: 6.0                      # dashed lane dividers: gap length

buildings:                             # boxes along both sides, behind the sidewalks
  setback_m: [0.5, 5.0]                # facade distance behind the sidewalk (varying setbacks)
  width_m: [6.0, 22.0]                 # along-road length
  depth_m: [8.0, 16.0]
  height_m: [5.0, 22.0]
  gap_m: [0.0, 8.0]                    # free space between neighbouring buildings
  floor_height_m: 3.0                  # window rows repeat with this pitch (none on the ground floor)
  window_spacing_m: [2.2, 3.2]         # range of the window columns' pitch

poles:
  spacing_m: [15.0, 40.0]              # along-road distance between poles, each side
  height_m: [4.5, 7.5]
  thickness_m: 0.2
  kerb_offset_m: 0.5                   # distance from the kerb edge onto the sidewalk

cars:                                  # textured cuboids, KITTI sizes l, h, w
  length_m: [3.5, 4.8]
  height_m: [1.4, 1.7]
  width_m: [1.5, 1.9]
  min_gap_m: 1.0                       # minimum bumper-to-bumper gap in a lane or parking strip
  parked_mean_gap_m: 6.0               # parked cars: mean extra gap (exponential) -> density
  parked_empty_probability: 0.25       # chance that a parking slot stays empty
  oncoming_speed_mps: [7.0, 14.0]      # each oncoming lane draws its speed from this range
  oncoming_mean_gap_m: 40.0            # mean extra gap between oncoming cars -> density
  same_direction_speed_mps: [5.0, 15.0]  # lanes beside the ego lane, same direction (slower and faster)
  same_direction_mean_gap_m: 35.0
  speed_spread_mps: 0.6                # per-car spread around the lane speed (leaders faster: no collisions)
  ego_speed_probability: 0.5           # chance of a car ahead in the ego lane at exactly the ego speed
  ego_speed_distance_m: [10.0, 25.0]   # gap between the ego and that car
  lateral_jitter_m: 0.25               # per-car lateral offset of moving cars inside their lane
  large_vehicle_probability: 0.0       # chance that a vehicle is a van or a truck (half each; classes Van, Truck)
  van_length_m: [4.4, 5.4]
  van_height_m: [1.9, 2.5]
  van_width_m: [1.8, 2.1]
  truck_length_m: [6.5, 12.0]
  truck_height_m: [2.8, 3.6]
  truck_width_m: [2.3, 2.55]

lighting:                              # Lambertian shade = ambient + diffuse * max(0, n . sun); no shadows
  sun_azimuth_deg: 35.0                # from the road's start direction (+z) towards the right (+x)
  sun_elevation_deg: 40.0
  ambient: 0.4
  diffuse: 0.55
  sky_horizon_rgb: [0.78, 0.84, 0.9]   # sky colour depends on the ray direction only
  sky_zenith_rgb: [0.35, 0.55, 0.85]

textures:                              # periodic 1/f noise tiles sampled in world / object coordinates
  seed: null                           # tile seed; null = the drive seed
  tile_size: 256                       # texels per tile side (power of two)
  fine_scale_m: 0.035                  # metres per texel of the fine layer
  coarse_scale_m: 0.33                 # metres per texel of the coarse layer
  fine_contrast: 0.55                  # relative amplitude of the fine layer
  coarse_contrast: 0.25                # relative amplitude of the coarse layer
  filter_px: 0.5                       # anti-aliasing: textures are prefiltered by each ray's footprint on the
                                       # surface, a Gaussian of this std in pixels; 0 = point sampling (aliased)
  max_taps: 1                          # taps along the footprint's long axis: 1 = filter by the long axis
                                       # (isotropic); up to 8 = anisotropic, sharper at grazing angles, slower

objects:
  min_visible_pixels: 1                # a car is listed when at least this many of its pixels are visible
  occlusion_thresholds: [0.1, 0.5]     # hidden fraction of its pixels: < 0.1 -> 0, < 0.5 -> 1, else 2
