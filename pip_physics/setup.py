"""ament_python package pip_physics (see package.xml)."""

from glob import glob

from setuptools import Extension, find_packages, setup

package_name = "pip_physics"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml")),
    ],
    # the physics step's fixed-size kernels (plain C, Python headers only; a C compiler is already needed for
    # pip_msgs): built in place by the editable install of `make setup`
    ext_modules=[Extension("pip_physics.core._kernels", ["pip_physics/core/_kernels.c"],
                           extra_compile_args=["-O3", "-std=c99"])],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="PIP ROS 2 maintainers",
    maintainer_email="pip-ros2@example.org",
    description="Humanoid model, dual PD controller and QP physics optimizer of the PIP ROS 2 suite.",
    license="BSD-3-Clause",
    extras_require={"test": ["pytest"]},
    entry_points={
        "console_scripts": [
            "physics = pip_physics.entry:physics",
        ],
    },
)
