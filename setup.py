import glob

from setuptools import find_packages, setup

PACKAGE = "bifocal_reid_ros"

# Executables: `ros2 run bifocal_reid_ros <name>` resolves to lib/bifocal_reid_ros/<name>.
NODES = ["camera_node", "dewarp_node", "disparity_node", "detector_node",
         "reid_node", "height_node", "fusion_node"]
TOOLS = {
    "bifocal_calibrate": "calibrate",
    "bifocal_rig": "rig_tool",
    "bifocal_tables": "tables",
    "bifocal_stereo_eval": "stereo_eval",
    "bifocal_train": "train",
    "bifocal_eval": "evaluate",
    "bifocal_sim": "sim",
    "bifocal_bag": "bag",
    "bifocal_graph": "graph",
    "bifocal_experiment": "experiment",
    "bifocal_detect": "detect",
    "bifocal_detect_eval": "detect_eval",
    "bifocal_container": "container",
}

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=[PACKAGE, f"{PACKAGE}.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob.glob("config/*.yaml") + glob.glob("config/*.xml")),
        (f"share/{PACKAGE}/config/scenarios", glob.glob("config/scenarios/*.yaml")),
        (f"share/{PACKAGE}/launch", glob.glob("launch/*.py")),
    ],
    install_requires=["setuptools"],
    zip_safe=False,
    maintainer="bifocal_reid_ros maintainers",
    description="Bifocal stereo person re-identification for ROS 2",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [f"{n} = {PACKAGE}.nodes.{n}:main" for n in NODES]
        + [f"{exe} = {PACKAGE}.cli.{mod}:main" for exe, mod in TOOLS.items()],
    },
)
