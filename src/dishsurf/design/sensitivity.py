"""The target sensitivity (seeds/000 s4-s5), kept importable here.

It lives in :mod:`dishsurf.photogrammetry.sensitivity`: how a normal motion of a
target shows in its camera is what the photogrammetry reads
(:mod:`dishsurf.photogrammetry.displacement`) as well as what the design tables and the
coverage study tabulate, so it sits in the lower layer and is re-exported here.
"""

from dishsurf.photogrammetry.sensitivity import TargetSensitivity, paper_normal, sensitivity

__all__ = ["TargetSensitivity", "paper_normal", "sensitivity"]
