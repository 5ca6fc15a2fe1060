"""cfflock: a ground station that flies a flock of Crazyflies with Spatial Predictive Control."""

__version__ = "0.1.0"
