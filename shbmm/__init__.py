"""shbmm: face recognition under unknown lighting and pose with a Spherical Harmonic Basis
Morphable Model (Zhang, Wang & Samaras 2005), and an evaluation harness around it."""

__version__ = "0.1.0"
