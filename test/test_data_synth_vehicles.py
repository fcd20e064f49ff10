"""Vans and trucks in the synthetic world: off by default, labelled by class, sizes in their ranges."""

import numpy as np

from objdepth_ros.synth.config import config_from_dict
from objdepth_ros.synth.scene import Scene, vehicle_class


def test_default_world_has_cars_only_and_large_vehicles_come_with_their_classes_and_sizes():
    small = {"frames": 20, "camera": {"width": 160, "height": 48}}
    default = Scene(config_from_dict(small), seed=4)
    assert {vehicle_class(s) for s in default.cars.size} == {"Car"}
    cfg = config_from_dict({**small, "cars": {"large_vehicle_probability": 0.6}})
    cars = Scene(cfg, seed=4).cars
    classes = np.array([vehicle_class(s) for s in cars.size])
    assert {"Car", "Van", "Truck"} <= set(classes)
    share = float(np.mean(classes != "Car"))
    assert 0.45 < share < 0.75, share
    c = cfg.cars
    for name, (length, height, width) in (("Van", (c.van_length_m, c.van_height_m, c.van_width_m)),
                                          ("Truck", (c.truck_length_m, c.truck_height_m, c.truck_width_m))):
        size = cars.size[classes == name]
        for k, rng in enumerate((length, height, width)):
            assert rng[0] <= size[:, k].min() and size[:, k].max() <= rng[1], (name, k)
