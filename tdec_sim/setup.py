from glob import glob

from setuptools import find_packages, setup

package_name = "tdec_sim"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml") + glob("config/*.xml")),
        (f"share/{package_name}/maps", glob("maps/*.yaml") + glob("maps/*.pgm")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="tdec developers",
    maintainer_email="tdec@example.com",
    description="pymunk multi-robot worlds with per-task reward decomposition, and the ROS 2 world node",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "world = tdec_sim.ros.world_node:main",
        ],
    },
)
