import os
from glob import glob

from setuptools import find_packages, setup

package_name = "eha_fdd"


def tree_data_files(src, dest):
    """(dest/subdir, [files]) pairs for every file under src, keeping subdirectories."""
    pairs = []
    for root, _dirs, files in os.walk(src):
        if files:
            rel = os.path.relpath(root, src)
            target = dest if rel == "." else os.path.join(dest, rel)
            pairs.append((target, sorted(os.path.join(root, f) for f in files)))
    return sorted(pairs)


setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        *tree_data_files("bags", "share/" + package_name + "/bags"),
    ],
    # ROS deps come from the system on a ROS install (package.xml/rosdep) and from requirements.txt in a venv.
    install_requires=["setuptools"],
    zip_safe=True,
    maintainer="eha_fdd developers",
    maintainer_email="eha-fdd@example.com",
    description="Real-time jam detector for electro-hydrostatic actuators (observer-based, 1 ms)",
    license="Apache-2.0",
    python_requires=">=3.10",
    tests_require=["pytest"],
    entry_points={
        "console_scripts": [
            "eha-fdd = eha_fdd.app.cli:main",
            "detector = eha_fdd.ros.detector:main",
            "evaluator = eha_fdd.ros.evaluator:main",
            "bench = eha_fdd.ros.bench:main",
            "foxglove = eha_fdd.ros.foxglove:main",
        ],
    },
)
