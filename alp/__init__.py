"""alp: Action-Aware Embodied Learning for Perception."""
__version__ = "0.1.0"
