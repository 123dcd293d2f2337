"""KITTI raw support: calibration chain, OXTS records, timestamps, velodyne, the bag converter."""

from dynadepth_core.data.kitti.calib import CameraCalib, KittiCalib, load_calib
from dynadepth_core.data.kitti.converter import ConversionSummary, ConvertOptions, convert_drive
from dynadepth_core.data.kitti.errors import KittiError
from dynadepth_core.data.kitti.timestamps import parse_stamp_ns, read_timestamps

__all__ = [
    "CameraCalib",
    "ConversionSummary",
    "ConvertOptions",
    "KittiCalib",
    "KittiError",
    "convert_drive",
    "load_calib",
    "parse_stamp_ns",
    "read_timestamps",
]
