"""Rosbag playback testing: replay a recorded flight through the controller and compare.

``python -m dq_nmpc_ros.tools.bag replay BAG [--params FILE] [--controller dq|baseline]
[--json FILE] [--plot FILE] [--expect FILE|recorded] [--tolerance X]
[--record-expectation FILE] [--live]`` (docs/replay.md):

- offline (default): the bag's odometry and reference, in stamp order, through the
  controller node's own conversions and core (:mod:`.bag_inputs`, :mod:`.schedule`,
  :mod:`.engine`), deterministic, faster than real time, without ROS processes; exactly
  the odometry the live controller solved, in the flight phase it was in, when the bag holds
  ``controller/step`` (else a stated approximation); with the parameters the flight ran with
  (``params.yaml`` in the bag folder, :mod:`.params`);
- ``--live`` (:mod:`.live`): the same through a controller process fed by ``bag play
  --clock`` with ``use_sim_time``, its setpoints recorded;
- the comparison with the recorded commands, expectations for regression tests
  (:mod:`.compare`) and the summary (:mod:`.offline`); the command line :mod:`.cli`; the
  helper for a user's own pytest suite :mod:`.testing`; the figure
  :mod:`dq_nmpc_ros.tools.plots`.
"""

#: Two stamps closer than this (s) are the same stamp: floats of epoch times resolve ~0.24 µs.
STAMP_MATCH_S = 1e-6
#: Commands differ when a quantity differs by more than this (N, rad/s), unless told.
DEFAULT_TOLERANCE = 1e-6
