from glob import glob

from setuptools import find_packages, setup

package_name = "tdec_policy"

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{package_name}"]),
        (f"share/{package_name}", ["package.xml"]),
        (f"share/{package_name}/config", glob("config/*.yaml") + glob("config/*.json")),
        (f"share/{package_name}/launch", glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="tdec developers",
    maintainer_email="tdec@example.com",
    description="MADPG-TDec, MAQ-TDec and baselines, the tdec CLI, and the ROS 2 agent/trainer/recorder nodes",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "tdec = tdec_policy.cli:main",
            "agent = tdec_policy.ros.agent_node:main",
            "trainer = tdec_policy.ros.trainer_node:main",
            "record = tdec_policy.ros.record:main",
            "deploy = tdec_policy.ros.deploy_node:main",
            "view = tdec_policy.ros.view_node:main",
        ],
    },
)
