"""The synthetic benchmark: procedural Pascal-like and CUB-like source collections.

``generate`` (the generator: scenes, masks, detections, writing), ``shapes`` (the 12
Pascal3D+ categories, one module per family), ``birds`` (the CUB-like bird family),
``parts`` (mesh primitives and assembly) and ``texture`` (appearance, backgrounds).
"""

from pipeline.data.synth.generator import (
    FAMILIES,
    Group,
    build_shape,
    generate,
    generate_cub,
    generate_p3d,
    groups,
    instance_rng,
)

__all__ = [
    "FAMILIES",
    "Group",
    "build_shape",
    "generate",
    "generate_cub",
    "generate_p3d",
    "groups",
    "instance_rng",
]
