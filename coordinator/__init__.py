"""The coordinator: pure cores (no network) and the Zenoh node around them.

Pure cores, each testable on its own:

* :mod:`coordinator.grasps` -- grasp candidates for a box (thesis 2.3.1), object frame.
* :mod:`coordinator.assignment` -- exact makespan assignment of robots to grasps and teams.
* :mod:`coordinator.schedule` -- synchronized arrival at pre-grasp, re-timing on slips.
* :mod:`coordinator.carry` -- object trajectory, ``T_obj(t) T_grasp`` references, time scaling.
* :mod:`coordinator.fusion` -- several robots' ObjectDetections fused into one box estimate.
* :mod:`coordinator.phases` -- the phase machine: observations in, goals and transitions out.
* :mod:`coordinator.store` -- the SQLite task store that a restarted coordinator resumes from.
* :mod:`coordinator.objects` -- object tracking: detections grouped, fused and named.
* :mod:`coordinator.stance` -- where the bases stand for the tool poses of a carry.
* :mod:`coordinator.links` -- when a robot's Zenoh session looks split.
* :mod:`coordinator.supervisor` -- the task supervisor: events in, actions out; stages, holds,
  reassignment, restore.

:mod:`coordinator.node` is the transport around the supervisor: the Zenoh session, decoding,
and the dispatch of its actions (goals through :mod:`coordinator.goal_sender`).
"""
