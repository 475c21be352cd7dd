rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 2995000000
  files:
  - duration:
      nanoseconds: 2995000000
    message_count: 360
    path: circle_bag.mcap
    starting_time:
      nanoseconds_since_epoch: 995000000
  message_count: 360
  relative_file_paths:
  - circle_bag.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 995000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 60
    topic_metadata:
      name: /reference/trajectory
      offered_qos_profiles: []
      serialization_format: cdr
      type: trajectory_msgs/msg/MultiDOFJointTrajectory
      type_description_hash: 
        RIHS01_3a18fd095292a65cfde8833c72985a30af981f3ec44494655c6267262b443a4a
  - message_count: 300
    topic_metadata:
      name: /odom
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: 
        RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  version: 9
