"""ament_python build of the covis ROS 2 bridge (`colcon build` in a workspace holding this
folder). covisd_client.py is a link to clients/python/covisd_client.py: one client, installed
beside the package."""

from glob import glob

from setuptools import setup

PACKAGE = "covis_ros2"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    py_modules=["covisd_client"],
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/launch", glob("launch/*.launch.py")),
        (f"share/{PACKAGE}/config", glob("config/*.yaml")),
    ],
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="covis",
    maintainer_email="covis@example.org",
    description="ROS 2 bridge of covisd: relative poses in REP 103, TF, diagnostics",
    license="Apache-2.0",
    tests_require=["pytest"],
    entry_points={"console_scripts": [f"covis_bridge = {PACKAGE}.bridge:main"]},
)
