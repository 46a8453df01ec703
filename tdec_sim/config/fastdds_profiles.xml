<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile every tdec node loads unless FASTRTPS_DEFAULT_PROFILES_FILE names another
  (tdec_sim.ros.plumbing.use_dds_profile). One change from Fast DDS's defaults: a reliable writer
  announces its unacknowledged samples every 0.1 s instead of every 3 s, so a sample lost on the way
  (shared memory to a process that was not running, a full socket) is repaired within a tenth of the
  lockstep world's 1 s action timeout instead of after it. A writer sends these heartbeats only while
  it has unacknowledged samples.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <data_writer profile_name="tdec_reliable_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
    </data_writer>
  </profiles>
</dds>
