"""The coordinator: pure cores (no network) and the Zenoh node around them.

Pure cores, each testable on its own:

* :mod:`coordinator.grasps` -- grasp candidates for a box (thesis 2.3.1), object frame.
* :mod:`coordinator.assignment` -- exact makespan assignment of robots to grasps and teams.
* :mod:`coordinator.schedule` -- synchronized arrival at pre-grasp, re-timing on slips.
* :mod:`coordinator.carry` -- object trajectory, ``T_obj(t) T_grasp`` references, time scaling.
* :mod:`coordinator.fusion` -- several robots' ObjectDetections fused into one box estimate.
* :mod:`coordinator.phases` -- the phase machine: observations in, goals and transitions out.
* :mod:`coordinator.store` -- the SQLite task store that a restarted coordinator resumes from.
"""
