"""shiner-uav: a drone swarm controller following the golden shiner rule."""

__version__ = "0.1.0"
