"""Modal analysis of rotating multi-packet blade systems."""
__version__ = "0.1.0"
