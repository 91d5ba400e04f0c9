<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS participant profile of the piezo stage graph (piezo_msgs_py.ros_util.fastdds_profile).
     Used by every process piezo-lab starts and by every node of the suite however it is started
     (runner.run_nodes sets it before rclpy starts), unless FASTRTPS_DEFAULT_PROFILES_FILE is set.
     With Fast DDS's defaults a node started by `ros2 run` lost the response to about 1 in 100
     parameter calls on a busy machine (8 clients at once calling set_parameters, each from a new
     participant as `ros2 param set` makes one: 8 of 720 calls unanswered after 15 s; with this
     profile 0 of 960); the client then waits for it forever.
     Why: a node killed with SIGKILL sends no goodbye; with the default 20 s lease the others keep
     it (and keep sending it data) for 20 s, and a restarted node's participant is announced only
     5 times at 100 ms. Here: lease 3 s, announced every 0.5 s, 20 initial announcements at 50 ms.
     A killed node is restarted only after its lease (ros_util.restart_delay): a new process gets
     the dead one's participant id and shared-memory port, and while the others still count the
     dead participant alive, 1 in 4 restarted plants received no command through it. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="piezo_graph" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration><sec>3</sec></leaseDuration>
            <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
            <initialAnnouncements>
              <count>20</count>
              <period><sec>0</sec><nanosec>50000000</nanosec></period>
            </initialAnnouncements>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <!-- Reliable writers announce what they sent (heartbeat) every 50 ms instead of 3 s: a
         sample a busy reader's transport dropped (its shared-memory port full under a flood)
         is repaired within a lookahead, not seconds later, when it is long stale. -->
    <data_writer profile_name="piezo_graph_writer" is_default_profile="true">
      <times>
        <heartbeatPeriod><sec>0</sec><nanosec>50000000</nanosec></heartbeatPeriod>
        <nackResponseDelay><sec>0</sec><nanosec>1000000</nanosec></nackResponseDelay>
      </times>
    </data_writer>
  </profiles>
</dds>
