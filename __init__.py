"""skyfire: volumetric clouds rendered fast with the paper's shadow-buffer light sweep
(first-order scattering, voxel textures, OpenCL on PoCL), config-driven frame sequences
and a Python API. Lightning and explosion fire are on the way."""

__version__ = "0.1.0"
