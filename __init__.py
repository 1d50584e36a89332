"""skyfire: clouds, lightning and explosion fire rendered with shadow-buffer light sweeps."""

__version__ = "0.1.0"
