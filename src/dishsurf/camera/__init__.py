"""Camera models: intrinsics, poses in the world, projection and back-projection.

Frames and pixels follow OpenCV (camera x right, y down, z along the optical axis;
pixel centres at integers). See :mod:`dishsurf.camera.model`.
"""

from dishsurf.camera.model import Camera, Intrinsics, Pose, pose_from_aim, pose_from_angles

__all__ = ["Camera", "Intrinsics", "Pose", "pose_from_aim", "pose_from_angles"]
