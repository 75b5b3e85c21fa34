"""ament_python package pip_kinematics (see package.xml)."""

from glob import glob

from setuptools import Extension, find_packages, setup

package_name = "pip_kinematics"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    package_data={package_name: ["weights/*.pt", "weights/*.md"]},  # the shipped weights + model card
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml")),
    ],
    # forward kinematics and the int8 RNN step in plain C (Python headers only): built in place by the editable
    # install of `make setup`
    ext_modules=[Extension("pip_kinematics.core._kernels", ["pip_kinematics/core/_kernels.c"],
                           extra_compile_args=["-O3", "-std=c99"], libraries=["m"])],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="PIP ROS 2 maintainers",
    maintainer_email="pip-ros2@example.org",
    description="Body model, IMU ingest/calibration and kinematics networks of the PIP ROS 2 suite.",
    license="BSD-3-Clause",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "imu_ingest = pip_kinematics.entry:imu_ingest",
            "kinematics = pip_kinematics.entry:kinematics",
            "pip-train = pip_kinematics.entry:train",
            "pip-build-cache = pip_kinematics.entry:build_cache",
            "pip-evaluate-split = pip_kinematics.entry:evaluate_split",
        ],
    },
)
