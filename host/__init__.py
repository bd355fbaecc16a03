"""Host-side tools for model-less active compliance of tendon-driven continuum robots."""

__version__ = "0.1.0"
