"""softsense: co-design of strain-sensor placement and task models for soft robots."""

__version__ = "0.1.0"
