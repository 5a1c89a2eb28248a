"""promplan.geometry: robot models, kinematics, CLIK, scenes, collision, MuJoCo validation."""

from promplan.exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "robot": ("Robot", "available_robots", "load_robot", "load_robot_from_file"),
    "kinematics": ("compute_reach", "frame_jacobians", "frame_poses", "frame_positions"),
    "scene": ("Obstacle", "Scene", "pose_from_position_quaternion",
              "position_quaternion_from_pose"),
    "collision": ("CollisionChecker", "TrajectoryCollisionReport", "available_backends",
                  "check_trajectory", "distance_jacobians", "get_checker",
                  "trajectory_in_collision"),
    "clik": ("CLIKOptions", "CLIKSolver", "IKResult", "TrajectoryIKResult", "solve_clik",
             "solve_clik_trajectory"),
    "validation": ("ValidationReport", "plot_tracking", "render_frames",
                   "validate_trajectory"),
})
