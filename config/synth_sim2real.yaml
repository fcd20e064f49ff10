# Synthetic world for a depth model that must also work on a real camera (sim-to-real; docs/real-frames.md):
# the default world (config/synth_default.yaml) with what real KITTI streets have and it lacks: vans and
# trucks beside the cars, denser traffic, and more often a vehicle close ahead in the ego lane.
# Only these keys differ from the default; the test drives of the demo stay in the default world.
cars:
  large_vehicle_probability: 0.3       # vans and trucks among the vehicles (half each)
  parked_mean_gap_m: 3.0               # denser parking (default 6)
  same_direction_mean_gap_m: 15.0      # denser traffic beside the ego (default 35)
  oncoming_mean_gap_m: 25.0            # (default 40)
  ego_speed_probability: 0.7           # a vehicle ahead in the ego lane at the ego speed (default 0.5)
  ego_speed_distance_m: [6.0, 20.0]    # and nearer (default 10-25 m)
