"""Gaze predictors: a UNet with a ResNet18 encoder and a spatial-softmax readout.

``python -m fovit_robot.gaze train|eval`` trains and evaluates one on a recorded dataset.
"""

from fovit_robot.gaze.unet import GazeUNet, load_gaze_model, save_gaze_model, spatial_softmax

__all__ = ["GazeUNet", "load_gaze_model", "save_gaze_model", "spatial_softmax"]
