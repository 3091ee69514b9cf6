"""Cooperative localization (Chapter 5): joint EKF of N planar robots and the Householder QRs.

Public API::

    from activesense.cl import jacobian, householder_qr, modified_householder_qr
    from activesense.cl import jacobian_blocks, PairBlocks, modified_householder_qr_blocks
    from activesense.cl import (pose_jacobians, propagate_pose, propagate_robot, propagate_joint,
                                RelativeObservations, LandmarkObservations, cl_update,
                                CLUpdateResult)

References
----------
Dissertation (shared/seed), Chapter 5 (Sections 5.3-5.6, Algorithms 5 and 6).
"""

from activesense.cl.measurement import (
    all_pairs,
    jacobian,
    jacobian_blocks,
    landmark_blocks,
    landmark_jacobian,
    landmark_predict,
    relative_blocks,
    relative_predict,
)
from activesense.cl.motion import pose_jacobians, propagate_joint, propagate_pose, propagate_robot
from activesense.cl.qr import (
    PairBlocks,
    QRInfo,
    householder_qr,
    modified_householder_qr,
    modified_householder_qr_blocks,
    modified_householder_qr_blocks_info,
    modified_householder_qr_info,
)
from activesense.cl.update import (
    METHODS,
    CLUpdateResult,
    LandmarkObservations,
    RelativeObservations,
    cl_update,
    wrap_states,
)

__all__ = [
    "METHODS",
    "CLUpdateResult",
    "LandmarkObservations",
    "PairBlocks",
    "QRInfo",
    "RelativeObservations",
    "all_pairs",
    "cl_update",
    "householder_qr",
    "jacobian",
    "jacobian_blocks",
    "landmark_blocks",
    "landmark_jacobian",
    "landmark_predict",
    "modified_householder_qr",
    "modified_householder_qr_blocks",
    "modified_householder_qr_blocks_info",
    "modified_householder_qr_info",
    "pose_jacobians",
    "propagate_joint",
    "propagate_pose",
    "propagate_robot",
    "relative_blocks",
    "relative_predict",
    "wrap_states",
]
