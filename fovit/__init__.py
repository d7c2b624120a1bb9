"""fovit: foveated vision transformer components.

Patterns say where tokens come from, the Foveator cuts them out of a batch of images around per-sample
gaze, and the ViT encodes them. Nothing heavy runs at import time.
"""

__version__ = "0.1.0"
