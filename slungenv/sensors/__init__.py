"""Sensors: omnidirectional camera, tag detector, camera measurement pipeline, IMU, pose."""

from slungenv.sensors.camera import (
    DEFAULT_CALIBRATION,
    R_MC,
    CameraCalibration,
    camera_extrinsics,
    world_to_camera,
)
from slungenv.sensors.detector import TagDetection, TagDetector
from slungenv.sensors.imu import Imu, ImuNoise, ImuSample, imu_truth
from slungenv.sensors.measurement import (
    CameraMeasurement,
    CameraSensor,
    tag_center_world,
    tag_range,
    view_tag,
)
from slungenv.sensors.pose import PoseMeasurement, PoseNoise, PoseSensor

__all__ = [
    "DEFAULT_CALIBRATION",
    "R_MC",
    "CameraCalibration",
    "CameraMeasurement",
    "CameraSensor",
    "Imu",
    "ImuNoise",
    "ImuSample",
    "PoseMeasurement",
    "PoseNoise",
    "PoseSensor",
    "TagDetection",
    "TagDetector",
    "camera_extrinsics",
    "imu_truth",
    "tag_center_world",
    "tag_range",
    "view_tag",
    "world_to_camera",
]
