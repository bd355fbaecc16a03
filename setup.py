"""Which files the wheel carries: the `host` packages with their TOML data, and the protocol schema from firmware/."""

from setuptools import find_namespace_packages, setup

# Namespace discovery so data-only folders (host/sim/presets/...) are packages too, and every *.toml in them ships.
# firmware/protocol/ is mapped in as host.protocol_data: the one messages.toml stays where the firmware's code
# generator reads it, and an installed `host` reads the same file through importlib.resources (no copy in the tree).
setup(
    packages=[*find_namespace_packages(include=["host", "host.*"], exclude=["*__pycache__*"]), "host.protocol_data"],
    package_dir={"host.protocol_data": "firmware/protocol"},
    package_data={"": ["*.toml"]},
)
