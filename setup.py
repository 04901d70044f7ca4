"""The repository's top-level folders install as subpackages of one import package, `mrmap`
(`protocol/` is `mrmap.protocol`, ...), so the distribution claims no other top-level name."""

from setuptools import find_packages, setup

FOLDERS = ("protocol", "mapping", "center", "robot_agent", "sim2d", "deploy")

setup(
    packages=["mrmap", *(f"mrmap.{p}" for p in find_packages(include=[f"{f}*" for f in FOLDERS]))],
    package_dir={"mrmap": "."},
    package_data={
        "mrmap.sim2d": ["worlds/*"],
        "mrmap.deploy": ["*.yml", "*.toml", "*.json5", "Dockerfile", "netns/*"],
    },
)
