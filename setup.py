"""ament_python package definition of dynadepth_ros (one package at the repository root)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "dynadepth_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["dynadepth_core", "dynadepth_core.*", "dynadepth_ros", "dynadepth_ros.*"]),
    package_data={"dynadepth_core": ["models/*.pt", "models/*.json"]},
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
        (f"share/{PACKAGE}/config", glob("config/*.rviz")),
        (f"share/{PACKAGE}/config/mappings", glob("config/mappings/*.yaml")),
        (f"share/{PACKAGE}/config/estimator", glob("config/estimator/*.yaml")),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
    ],
    install_requires=["setuptools"],
    extras_require={"test": ["pytest", "hypothesis", "gtsam"]},
    zip_safe=False,
    maintainer="dynadepth_ros maintainers",
    maintainer_email="maintainers@dynadepth.invalid",
    description="Metric monocular depth and camera-IMU fused ego-motion (DynaDepth) for ROS 2.",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "depth_node = dynadepth_ros.depth_node:main",
            "bag_player = dynadepth_ros.bag_player:main",
            "bag_recorder = dynadepth_ros.bag_recorder:main",
            "dynadepth = dynadepth_core.cli.main:main",
        ],
    },
)
