"""Robot control: Pinocchio kinematics and IK, grasps from perceived affordances, Ruckig
jerk-limited motion with online re-targeting, and execution in PyBullet (docs/control.md)."""
