<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile that `mmqn run` and `mmqn hil` apply to themselves unless one is set
     (controller/ros/dds_profile.py; the demo and the tests get it the same way), and that a
     camera driver on the robot should get too. The default shared-memory segment is 0.5 MB,
     smaller than one 640 x 480 16UC1 depth image (600 kB), so such frames fall back to
     fragmented UDP and a best-effort
     reader loses whole frames when the socket buffer overflows. An 8 MB segment carries them
     over shared memory. The built-in transports stay on, so nothing else changes.
     See docs/ros.md, Fast DDS and large frames. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_frames</transport_id>
      <type>SHM</type>
      <segment_size>8388608</segment_size>
      <maxMessageSize>4194304</maxMessageSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="mmqn_hil_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_frames</transport_id>
      </userTransports>
      <useBuiltinTransports>true</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
