"""The MCMR network: encoder, shape selection, deformation, pose, texture."""

from pipeline.model.deform import DeformNet
from pipeline.model.encoder import Encoder, EncoderOutput
from pipeline.model.mcmr import MCMR, MCMRConfig, MCMROutput
from pipeline.model.pose import CameraPrediction, PoseNet
from pipeline.model.shape_select import ShapeSelector, weighted_meanshape
from pipeline.model.texture import TextureDecoder

__all__ = [
    "MCMR",
    "CameraPrediction",
    "DeformNet",
    "Encoder",
    "EncoderOutput",
    "MCMRConfig",
    "MCMROutput",
    "PoseNet",
    "ShapeSelector",
    "TextureDecoder",
    "weighted_meanshape",
]
