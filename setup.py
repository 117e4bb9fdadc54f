"""ament_python package mcem_ros (Python packages mcem_ros and sim_nodes)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = "mcem_ros"

#: executables installed to lib/mcem_ros/ so that `ros2 run mcem_ros <exe>` finds them
NODES = {
    "learner": "mcem_ros.nodes.learner:main",
    "controller": "mcem_ros.nodes.controller:main",
    "reward": "mcem_ros.nodes.reward:main",
    "recorder": "mcem_ros.nodes.recorder:main",
    "tilt_estimator": "mcem_ros.nodes.tilt_estimator:main",
    "mdp2d_sim": "sim_nodes.mdp2d_sim:main",
    "helicopter_sim": "sim_nodes.helicopter_sim:main",
    "robba_sim": "sim_nodes.robba_sim:main",
    "gym_sim": "sim_nodes.gym_sim:main",
    "topics_driver": "mcem_ros.driver.topics:main",
    "mcem": "mcem_ros.cli:main",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["mcem_ros", "mcem_ros.*", "sim_nodes", "sim_nodes.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="mcem_ros maintainers",
    maintainer_email="maintainers@mcem-ros.example.org",
    description="Model-free robot control learning with Monte Carlo EM on ROS 2",
    license="Apache-2.0",
    entry_points={"console_scripts": [f"{name} = {target}" for name, target in NODES.items()]},
)
