"""skyfire: clouds, lightning and explosion fire generated and rendered fast with the
paper's shadow-buffer light sweep (voxel textures, first-order scattering with optional
multiple-scattering octaves, OpenCL on PoCL), config-driven frame sequences and a Python
API per phenomenon."""

__version__ = "0.1.0"
