<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS participant profile for a graph whose camera images (0.9-1.2 MB each) cross
     processes on one host: a shared-memory transport with 16 MiB segments carries them
     whole. With Fast DDS's default 512 KiB segment they go over UDP in 64 KB fragments,
     which a busy receiver drops from its socket buffer and the writer repairs only on a
     later heartbeat (an image seconds late). UDPv4 stays for discovery and for other
     hosts. Every participant maps one segment of segment_size in /dev/shm.
     Use: FASTRTPS_DEFAULT_PROFILES_FILE=<this file> for every node of the graph
     (tvf-demo and the benches set it; docs/graph_results.md). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>tvf_shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>tvf_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="tvf_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>tvf_shm_large</transport_id>
        <transport_id>tvf_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
