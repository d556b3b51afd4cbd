"""pybullet simulator bridge: the paper's five tasks with the real TIAGo++ model.

The bridge is a node of the dataflow graph (``python -m sim_bridge node``) and the judge of
success. Modules:

* :mod:`sim_bridge.scene`     scene files (data) and deterministic trial generation
* :mod:`sim_bridge.robot`     TIAGo++ URDF preparation and joint bookkeeping
* :mod:`sim_bridge.world`     building a trial in pybullet, collision queries
* :mod:`sim_bridge.sensors`   head RGB-D camera, segmentation, camera info
* :mod:`sim_bridge.occupancy` the global occupancy grid from scene geometry
* :mod:`sim_bridge.actuation`  move_base, trajectory execution and the success judge
* :mod:`sim_bridge.bridge`    the pure command -> messages object the node loop wraps
* :mod:`sim_bridge.wire`      message bodies, byte-identical to ``operators/api``
* :mod:`sim_bridge.demo`      scripted reference with pybullet IK (test-only)
"""
