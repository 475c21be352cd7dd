<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS 2.14 profile for dq_nmpc_ros processes (FASTRTPS_DEFAULT_PROFILES_FILE).

  Default participant profile with a fast SPDP announcement period: a subscriber that joins
  after its publisher discovers it in a few hundred milliseconds instead of the 2-3 s of the
  default 3 s announcement period. A participant that dies without saying goodbye is dropped
  after 5 s (default 20 s). Measured here (test/test_processes.py): 0.0-0.3 s with the
  profile, 2.2-2.4 s without. A peer that died without destroying its participant delays
  late joiners by 2-3 s again until its lease expires: stop nodes cleanly. The discovery
  range (localhost only) is still set by ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; this file
  does not change transports or peers.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="dq_nmpc_ros_localhost" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration>
              <sec>5</sec>
              <nanosec>0</nanosec>
            </leaseDuration>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>200000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
