"""Closed-loop flight: sim, reference and controller as separate ROS 2 processes.

``python -m dq_nmpc_ros.tools.flight --trajectory {hover,circle,lissajous} --duration S
[--controller dq|baseline] [--rate HZ] [--params FILE] [--bag DIR] [--json FILE] [--px4]
[--soak S] [--vehicle NAME] [--v-max V] [--seed N] [--skip S] [--domain-id N]
[--ready-timeout S]`` (the job of ``ros2 launch`` + ``ros2 bag record``, without them):

1. a fresh random ``ROS_DOMAIN_ID``, loopback-only discovery, the fast-discovery Fast DDS
   profile (:func:`dq_nmpc_ros.ros.processes.ros_environment`) for the children and the
   monitor node;
2. ``python -m dq_nmpc_ros.tools.bag record`` (default ``out/flight-<time>/bag``) of ``odom``,
   ``sim/ground_truth``, ``reference/trajectory``, ``cmd/rates_thrust``, ``cmd/wrench``,
   ``diagnostics`` (+ ``px4/odom``, ``px4/battery`` with ``--px4``);
3. the vehicle: the ``sim`` node at the reference's start, or with ``--px4`` ``px4_sim`` on a
   free loopback UDP port and the ``px4_bridge`` node;
4. the ``controller`` (``odom`` remapped to ``px4/odom`` with ``--px4``) until its setpoints
   arrive; with ``--px4`` a stream of ``pre_offboard_stream_s`` + 0.5 s, then
   ``/px4_bridge/offboard`` and ``/px4_bridge/arm``, both required to succeed;
5. the ``reference`` node; flies ``--duration`` s; stops every process (also on Ctrl-C,
   SIGTERM or an error);
6. the summary from the bag: position / orientation RMSE of ``sim/ground_truth`` (or
   ``px4/odom``) against the reference window interpolated at each stamp, skipping the
   first ``--skip`` s; the control rate; the controller's latency and step time.

Modules: :mod:`~.cli` (options, main, exit codes), :mod:`~.params` (parameter files),
:mod:`~.plan` (what to start), :mod:`~.run` (the processes, one flight), :mod:`~.monitor`
(the live rclpy node), :mod:`~.metrics` (bag -> metrics), :mod:`~.soak`, :mod:`~.summary`
(text and JSON).
"""
