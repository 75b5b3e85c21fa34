"""ament_python package pip_bringup_scripts (see package.xml)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "pip_bringup_scripts"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml")),
        (f"share/{package_name}/launch", glob("launch/*.py")),
        (f"share/{package_name}/rviz", glob("rviz/*.rviz")),
        (f"share/{package_name}/data", glob("data/*.md")),
        (f"share/{package_name}/data/16_17", glob("data/16_17/*")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="PIP ROS 2 maintainers",
    maintainer_email="pip-ros2@example.org",
    description="Converters, replay/record, pipeline runner, evaluation, benchmarks and demo of the PIP ROS 2 suite.",
    license="BSD-3-Clause",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "pip-convert = pip_bringup_scripts.entry:convert",
            "pip-replay = pip_bringup_scripts.entry:replay",
            "pip-record = pip_bringup_scripts.entry:record",
            "pip-pipeline = pip_bringup_scripts.entry:pipeline",
            "pip-process = pip_bringup_scripts.entry:process",
            "pip-evaluate = pip_bringup_scripts.entry:evaluate",
            "pip-bench = pip_bringup_scripts.entry:bench",
            "pip-demo = pip_bringup_scripts.entry:demo",
            "pip-plot = pip_bringup_scripts.entry:plot",
            "pip_suite = pip_bringup_scripts.entry:suite",
        ],
    },
)
