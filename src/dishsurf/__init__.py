"""dishsurf: measure the surface of a large radio-telescope reflector and correct it.

The subpackages follow the data flow: ``geometry`` (the design surface and frames),
``pointcloud`` (measured points from instruments), ``surface`` (best-fit paraboloids
and surface metrics), ``io`` and ``plot`` (files and figures) and ``cli``.
"""

__all__ = ["__version__"]

__version__ = "0.1.0"
