"""Scene parameters of the synthetic driving world, loadable from YAML.

The dataclass defaults below are the single definition of every key; `config/synth_default.yaml`
documents the same keys and values for users (a test keeps the two equal). Lengths in metres, speeds in
metres per second, angles in degrees where the key says `_deg`, ranges as `[low, high]`.
"""

from __future__ import annotations

import dataclasses
import operator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config_io import dataclass_from_dict, read_yaml_mapping, to_plain

_WHAT = "synthetic world config"


@dataclass
class CameraConfig:
    width: int = 640  # output image width in pixels; K is KITTI's P_rect_02 scaled from 1242 x 375
    height: int = 192  # output image height in pixels
    height_m: float = 1.65  # camera height above the road (KITTI: 1.65 m)
    near_m: float = 0.05  # surfaces closer than this (camera z) are not rendered
    far_m: float = 400.0  # the world ends here: nothing farther is rendered (depth NaN, sky colour)


@dataclass
class JitterConfig:
    pitch_deg: float = 0.3  # amplitude of the smooth pitch oscillation (suspension)
    roll_deg: float = 0.2  # amplitude of the roll oscillation
    yaw_deg: float = 0.2  # amplitude of the yaw oscillation on top of the road heading
    height_m: float = 0.015  # amplitude of the camera height oscillation
    period_s: list[float] = field(default_factory=lambda: [0.8, 2.5])  # range of the oscillation periods


@dataclass
class EgoConfig:
    speed_mps: float = 10.0  # mean forward speed (about 1 m per frame at 10 Hz)
    speed_variation: float = 0.1  # relative amplitude of a slow speed oscillation
    speed_period_s: float = 20.0  # period of that oscillation
    lane_wander_m: float = 0.3  # lateral wander amplitude inside the ego lane
    lane_wander_period_m: float = 90.0  # along-road period of the wander
    jitter: JitterConfig = field(default_factory=JitterConfig)


@dataclass
class RoadConfig:
    lanes_per_direction: int = 2  # the ego drives in the rightmost lane; oncoming traffic on the left
    lane_width_m: float = 3.5
    parking_width_m: float = 2.2  # parking strip between the outer lane and the kerb, both sides
    sidewalk_width_m: float = 3.0
    kerb_height_m: float = 0.15  # sidewalks are slabs this high above the road
    sidewalk_slab_m: float = 12.0  # along-road length of one sidewalk slab (slabs follow the bends)
    turn_amplitude_m: float = 6.0  # lateral amplitude of each of the road's two bend components
    turn_wavelength_m: list[float] = field(default_factory=lambda: [300.0, 700.0])  # range of bend wavelengths
    marking_width_m: float = 0.15  # lane-marking stripe width
    dash_length_m: float = 3.0  # dashed lane dividers: paint length
    dash_gap_m: float = 6.0  # dashed lane dividers: gap length


@dataclass
class BuildingConfig:
    setback_m: list[float] = field(default_factory=lambda: [0.5, 5.0])  # facade distance behind the sidewalk
    width_m: list[float] = field(default_factory=lambda: [6.0, 22.0])  # along-road length
    depth_m: list[float] = field(default_factory=lambda: [8.0, 16.0])
    height_m: list[float] = field(default_factory=lambda: [5.0, 22.0])
    gap_m: list[float] = field(default_factory=lambda: [0.0, 8.0])  # free space between neighbours
    floor_height_m: float = 3.0  # window rows repeat with this pitch
    window_spacing_m: list[float] = field(default_factory=lambda: [2.2, 3.2])  # window columns pitch range


@dataclass
class PoleConfig:
    spacing_m: list[float] = field(default_factory=lambda: [15.0, 40.0])  # along-road distance between poles
    height_m: list[float] = field(default_factory=lambda: [4.5, 7.5])
    thickness_m: float = 0.2
    kerb_offset_m: float = 0.5  # distance from the kerb edge onto the sidewalk


@dataclass
class CarConfig:
    length_m: list[float] = field(default_factory=lambda: [3.5, 4.8])  # KITTI-like size ranges (l, h, w)
    height_m: list[float] = field(default_factory=lambda: [1.4, 1.7])
    width_m: list[float] = field(default_factory=lambda: [1.5, 1.9])
    min_gap_m: float = 1.0  # minimum bumper-to-bumper gap between cars in a lane or parking strip
    parked_mean_gap_m: float = 6.0  # parked cars: mean extra gap (exponential); density control
    parked_empty_probability: float = 0.25  # chance that a stretch of parking strip is left empty
    oncoming_speed_mps: list[float] = field(default_factory=lambda: [7.0, 14.0])  # per-lane speed range
    oncoming_mean_gap_m: float = 40.0
    same_direction_speed_mps: list[float] = field(default_factory=lambda: [5.0, 15.0])  # non-ego lanes
    same_direction_mean_gap_m: float = 35.0
    speed_spread_mps: float = 0.6  # per-car spread around its lane speed (leaders faster: no collisions)
    ego_speed_probability: float = 0.5  # chance of a car ahead in the ego lane at exactly the ego speed
    ego_speed_distance_m: list[float] = field(default_factory=lambda: [10.0, 25.0])  # its distance ahead
    lateral_jitter_m: float = 0.25  # per-car lateral offset inside its lane (moving cars)
    # vans and trucks (KITTI classes Van, Truck) among the vehicles; 0 = cars only (the default world)
    large_vehicle_probability: float = 0.0  # chance that a vehicle is a van or a truck (half each)
    van_length_m: list[float] = field(default_factory=lambda: [4.4, 5.4])
    van_height_m: list[float] = field(default_factory=lambda: [1.9, 2.5])
    van_width_m: list[float] = field(default_factory=lambda: [1.8, 2.1])
    truck_length_m: list[float] = field(default_factory=lambda: [6.5, 12.0])
    truck_height_m: list[float] = field(default_factory=lambda: [2.8, 3.6])
    truck_width_m: list[float] = field(default_factory=lambda: [2.3, 2.55])


@dataclass
class LightingConfig:
    sun_azimuth_deg: float = 35.0  # sun direction: azimuth from the road's start direction towards the right
    sun_elevation_deg: float = 40.0
    ambient: float = 0.4  # Lambertian shade = ambient + diffuse * max(0, n . sun)
    diffuse: float = 0.55
    sky_horizon_rgb: list[float] = field(default_factory=lambda: [0.78, 0.84, 0.9])
    sky_zenith_rgb: list[float] = field(default_factory=lambda: [0.35, 0.55, 0.85])


@dataclass
class TextureConfig:
    seed: int | None = None  # texture tiles seed; null = derived from the drive seed
    tile_size: int = 256  # texels per side of the periodic noise tiles (power of two)
    fine_scale_m: float = 0.035  # metres per texel of the fine layer
    coarse_scale_m: float = 0.33  # metres per texel of the coarse layer
    fine_contrast: float = 0.55  # relative amplitude of the fine layer
    coarse_contrast: float = 0.25  # relative amplitude of the coarse layer
    filter_px: float = 0.5  # std in pixels of the footprint textures are prefiltered by; 0 = point sampling
    max_taps: int = 1  # texture taps along a footprint's long axis; > 1: anisotropic (sharper, slower)


@dataclass
class ObjectConfig:
    min_visible_pixels: int = 1  # a car is listed when at least this many of its pixels are visible
    occlusion_thresholds: list[float] = field(default_factory=lambda: [0.1, 0.5])  # hidden fraction: 0|1|2


@dataclass
class SynthConfig:
    frames: int = 200  # frames in the drive
    rate_hz: float = 10.0  # camera rate; stamp k = start_stamp_ns + k / rate_hz
    start_stamp_ns: int = 1_600_000_000_000_000_000  # fixed epoch of frame 0
    frame_id: str = "camera"
    camera: CameraConfig = field(default_factory=CameraConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    road: RoadConfig = field(default_factory=RoadConfig)
    buildings: BuildingConfig = field(default_factory=BuildingConfig)
    poles: PoleConfig = field(default_factory=PoleConfig)
    cars: CarConfig = field(default_factory=CarConfig)
    lighting: LightingConfig = field(default_factory=LightingConfig)
    textures: TextureConfig = field(default_factory=TextureConfig)
    objects: ObjectConfig = field(default_factory=ObjectConfig)

    def validate(self) -> None:
        """Raise ValueError naming the key when a value cannot produce a drive."""
        checks = [
            (self.frames >= 1, "frames must be >= 1"),
            (self.rate_hz > 0, "rate_hz must be > 0"),
            (self.camera.width >= 8 and self.camera.height >= 8, "camera.width/height must be >= 8 pixels"),
            (0 < self.camera.near_m < self.camera.far_m, "need 0 < camera.near_m < camera.far_m"),
            (self.camera.height_m > self.road.kerb_height_m, "camera.height_m must exceed road.kerb_height_m"),
            (self.ego.speed_mps > 0, "ego.speed_mps must be > 0"),
            (0 <= self.ego.speed_variation < 1, "ego.speed_variation must be in [0, 1)"),
            (self.road.lanes_per_direction >= 1, "road.lanes_per_direction must be >= 1"),
            (self.textures.tile_size >= 16 and self.textures.tile_size & (self.textures.tile_size - 1) == 0,
             "textures.tile_size must be a power of two >= 16"),
            (self.textures.filter_px >= 0, "textures.filter_px must be >= 0 (0 = point sampling)"),
            (self.textures.max_taps >= 1, "textures.max_taps must be >= 1"),
            (0 <= self.cars.ego_speed_probability <= 1, "cars.ego_speed_probability must be in [0, 1]"),
            (self.road.sidewalk_slab_m > 1, "road.sidewalk_slab_m must be > 1"),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"{_WHAT}: {message}")
        defaults = SynthConfig()
        for name in ("ego.jitter", "road", "buildings", "poles", "cars", "lighting", "objects"):
            section, default = operator.attrgetter(name)(self), operator.attrgetter(name)(defaults)
            for f in dataclasses.fields(section):
                value, expected = getattr(section, f.name), getattr(default, f.name)
                if not isinstance(expected, list):
                    continue
                if len(value) != len(expected):
                    raise ValueError(f"{_WHAT}: {name}.{f.name} must be a list of {len(expected)} numbers, got {value}")
                if len(value) == 2 and value[0] > value[1]:
                    raise ValueError(f"{_WHAT}: range {name}.{f.name} = {value} has low > high")


def config_from_dict(data: dict[str, Any] | None) -> SynthConfig:
    """A validated SynthConfig from a (possibly partial) nested dict; missing keys keep their defaults."""
    config = dataclass_from_dict(SynthConfig, data, what=_WHAT)
    config.validate()
    return config


def load_config(path: str | Path | None = None) -> SynthConfig:
    """Load a SynthConfig from YAML (partial files override the defaults); None gives the defaults."""
    if path is None:
        return config_from_dict({})
    data = read_yaml_mapping(path, _WHAT, see="config/synth_default.yaml")
    try:
        return config_from_dict(data)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from exc


def config_to_dict(config: SynthConfig) -> dict[str, Any]:
    """Plain nested dict of a config (for saving next to a drive or comparing)."""
    return to_plain(config)
