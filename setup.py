"""What setup.cfg cannot say: the shipped scenes, which stay in scenes/ at the repository root,
go into the wheel as the package torchagent.scenes_data (torchagent/shipped.py finds them in
either place). Everything else is declared in setup.cfg."""
from setuptools import find_packages, setup

setup(
    packages=find_packages(include=["torchagent", "torchagent.*", "controllers", "controllers.*"])
    + ["torchagent.scenes_data"],
    package_dir={"torchagent.scenes_data": "scenes"},
)
