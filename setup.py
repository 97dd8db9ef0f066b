"""Packages are found, not listed (everything else is in pyproject.toml).

Every package under ``rendezvous/``, and the MJCF models of the top-level
``models/`` folder (menagerie style: the robot and scene files stay at the top of
the repository), which the wheel carries as the package data ``rendezvous._models``.
``tests/test_wheel.py`` builds the wheel and checks that it holds every module and
data file of the source tree, then runs it from a fresh virtual environment.
"""

from setuptools import find_packages, setup

setup(
    packages=[*find_packages(include=["rendezvous", "rendezvous.*"]), "rendezvous._models"],
    package_dir={"rendezvous._models": "models"},
)
